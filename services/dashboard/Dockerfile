# optuna-dashboard on the Optuna database, with Optuna and psycopg 3 as in requirements.lock.
FROM python:3.11-slim
RUN pip install --no-cache-dir "optuna-dashboard==0.21.0" "optuna==5.1.0" \
        "psycopg[binary]==3.3.10" "SQLAlchemy==2.1.10" \
    && useradd --create-home dashboard
USER dashboard
EXPOSE 8080
CMD ["optuna-dashboard", "--help"]
