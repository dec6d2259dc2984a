"""COPS: all-day depth completion from thermal (or RGB) images and sparse LiDAR.

The package has two halves:

- the method: data loaders (``cops.data``), networks (``cops.networks``), the COPS losses
  (``cops.losses``), metrics (``cops.metrics``) and training (``cops.train``);
- the sweep service (``cops.sweep``): Optuna studies in a SQL store schedule training trials,
  MLflow tracks them, and the paper's tables are regenerated from the tracked runs.
"""

__version__ = "0.1.0"
