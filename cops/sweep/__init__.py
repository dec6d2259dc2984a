"""The experiment-sweep service: Optuna studies schedule training trials, MLflow tracks them."""
