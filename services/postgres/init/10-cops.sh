#!/bin/sh
# Runs once, when the postgres service starts on an empty volume (docker-entrypoint-initdb.d):
# the role `cops` and the three databases the services use.
#   optuna       Optuna's RDB storage (workers, coordinator, optuna-dashboard)
#   mlflow       MLflow's backend store (tracking server)
#   mlflow_auth  MLflow's basic-auth users and permissions (services/mlflow/basic_auth.ini)
# The password comes from the environment (COPS_DB_PASSWORD, from .env); psql quotes it.
set -eu
psql -v ON_ERROR_STOP=1 --username "$POSTGRES_USER" --dbname postgres \
    -v cops_password="$COPS_DB_PASSWORD" <<'SQL'
CREATE ROLE cops LOGIN PASSWORD :'cops_password';
CREATE DATABASE optuna OWNER cops;
CREATE DATABASE mlflow OWNER cops;
CREATE DATABASE mlflow_auth OWNER cops;
SQL
