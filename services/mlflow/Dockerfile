# The MLflow tracking server: MLflow as pinned in requirements.lock, with the `auth` extra
# (Flask-WTF: basic auth's CSRF protection) and psycopg 3 for the PostgreSQL backend store.
FROM python:3.11-slim
RUN pip install --no-cache-dir "mlflow[auth]==3.18.0" "psycopg[binary]==3.3.10" \
    && useradd --create-home mlflow \
    && mkdir /mlartifacts && chown mlflow /mlartifacts
USER mlflow
EXPOSE 5000
# The command (docker-compose.yml) passes the backend store, --serve-artifacts and the hosts.
CMD ["mlflow", "server", "--help"]
