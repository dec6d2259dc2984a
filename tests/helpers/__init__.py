"""Shared, non-fixture helpers for the test suite, grouped by concept.

``conftest.py`` files hold only pytest fixtures and hooks; test modules import shared helpers
from here, never from a ``conftest.py`` or another ``test_*.py`` (``tests/test_layout.py``).

- ``specs``: tiny sweep specs, ``write_spec``, store options for ``Sweep.load`` and the CLI.
- ``cli``: ``cops-sweep`` in-process (``run_cli``, ``cli_output``) and as a process
  (``cops_sweep``), and checks on what a command printed or left behind.
- ``recovery``: polling and inspecting a sweep while workers run, are killed and resume.
- ``services``: the scaled-out topology (PostgreSQL, ``mlflow server``, worker processes).
- ``tables``: cells and runs with known metrics, the paper's sweeps, a LaTeX tabular checker.
- ``batches``: tiny network batches and the synthetic data sets' frame size.
- ``trained``: one really trained model (a sweep trial), shared by the evaluation and
  prediction tests.
- ``ui``: the browser tests' stores and servers (``mlflow ui``, ``optuna-dashboard``).
- ``plugins``: the example network package, installed into a site folder as pip would.
"""
