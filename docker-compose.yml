# The sweep service scaled out (docs/scaling-out.md): PostgreSQL holding the Optuna and MLflow
# databases, an MLflow tracking server, optuna-dashboard, a one-shot coordinator that enqueues
# a spec, and GPU workers. Deployment data only; the logic lives in cops/sweep/.
#
#   cp .env.example .env && $EDITOR .env      # every password; .env is git-ignored
#   docker compose up -d --scale worker=4     # postgres, mlflow, dashboard, coordinator, workers
#   docker compose logs -f worker
#
# Credentials come from .env only. Nothing listens beyond this host by default: PostgreSQL is
# not published at all, and the two UIs are bound to ${COPS_UI_HOST} (127.0.0.1).

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: postgres
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}
      # services/postgres/init/ creates the role cops with this password and its databases.
      COPS_DB_PASSWORD: ${COPS_DB_PASSWORD:?set COPS_DB_PASSWORD in .env}
    volumes:
      - pgdata:/var/lib/postgresql/data
      - ./services/postgres/init:/docker-entrypoint-initdb.d:ro
    healthcheck:
      # Over TCP: during initialisation the server listens on its socket only, so a socket
      # check would pass before the init script has created the databases.
      test: ["CMD-SHELL", "pg_isready -h 127.0.0.1 -U postgres"]
      interval: 5s
      timeout: 5s
      retries: 20
    restart: unless-stopped

  mlflow:
    build: ./services/mlflow
    image: cops-mlflow:3.18.0
    command:
      - mlflow
      - server
      - --backend-store-uri
      - postgresql+psycopg://cops@postgres:5432/mlflow
      - --serve-artifacts
      - --artifacts-destination
      - /mlartifacts
      - --host
      - 0.0.0.0
      - --port
      - "5000"
      - --allowed-hosts
      - mlflow:5000,localhost:${MLFLOW_PORT:-5000},127.0.0.1:${MLFLOW_PORT:-5000}
      - --app-name
      - basic-auth
    environment:
      PGPASSWORD: ${COPS_DB_PASSWORD:?set COPS_DB_PASSWORD in .env}  # libpq: not in any URL
      MLFLOW_AUTH_CONFIG_PATH: /etc/mlflow/basic_auth.ini
      MLFLOW_AUTH_ADMIN_PASSWORD: ${MLFLOW_ADMIN_PASSWORD:?set MLFLOW_ADMIN_PASSWORD in .env}
      MLFLOW_FLASK_SERVER_SECRET_KEY: ${MLFLOW_SECRET_KEY:?set MLFLOW_SECRET_KEY in .env}
      # MLflow's job runner (Huey consumers for its GenAI jobs, which cops uses none of) slows
      # the server's start and keeps its consumers busy: off, as cops-sweep ui runs MLflow.
      MLFLOW_SERVER_ENABLE_JOB_EXECUTION: "false"
    volumes:
      - mlartifacts:/mlartifacts
      - ./services/mlflow/basic_auth.ini:/etc/mlflow/basic_auth.ini:ro
    ports:
      - ${COPS_UI_HOST:-127.0.0.1}:${MLFLOW_PORT:-5000}:5000
    depends_on:
      postgres:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:5000/health')"]
      interval: 10s
      timeout: 5s
      retries: 30
    restart: unless-stopped

  optuna-dashboard:
    build: ./services/dashboard
    image: cops-optuna-dashboard:0.21.0
    command:
      - optuna-dashboard
      - postgresql+psycopg://cops@postgres:5432/optuna
      - --host
      - 0.0.0.0
      - --port
      - "8080"
    environment:
      PGPASSWORD: ${COPS_DB_PASSWORD:?set COPS_DB_PASSWORD in .env}
    ports:
      - ${COPS_UI_HOST:-127.0.0.1}:${DASHBOARD_PORT:-8080}:8080  # no login: keep it on loopback
    depends_on:
      postgres:
        condition: service_healthy
    restart: unless-stopped

  coordinator:
    # One shot: create the study and the MLflow parent run, enqueue every missing cell x seed.
    build:
      context: .
      dockerfile: services/worker/Dockerfile
    image: cops-worker
    command:
      - cops-sweep
      - run
      - ${COPS_SPEC:-sweeps/ablation_contr.yaml}
      - --profile
      - ${COPS_PROFILE:-paper}
      - --workers
      - "0"
      - --no-progress
    environment: &cops-env
      COPS_STORAGE: postgresql+psycopg://cops@postgres:5432/optuna
      PGPASSWORD: ${COPS_DB_PASSWORD:?set COPS_DB_PASSWORD in .env}
      MLFLOW_TRACKING_URI: http://mlflow:5000
      MLFLOW_TRACKING_USERNAME: admin
      MLFLOW_TRACKING_PASSWORD: ${MLFLOW_ADMIN_PASSWORD:?set MLFLOW_ADMIN_PASSWORD in .env}
      COPS_RUNS_DIR: /app/cops-runs
    volumes: &cops-volumes
      # The dataset, at the spec's data.root (default data/MS2, relative to /app). Writable:
      # the pseudo-depth cache is written under it on first use.
      - ${COPS_DATA:-./data}:/app/data
      # Checkpoints keyed by cell and seed: a retry on any worker of this host resumes them.
      - runs:/app/cops-runs
    depends_on:
      postgres:
        condition: service_healthy
      mlflow:
        condition: service_healthy
    restart: "no"

  worker:
    # docker compose up -d --scale worker=N: each claims WAITING trials until none is left.
    image: cops-worker
    command:
      - cops-sweep
      - worker
      - ${COPS_SPEC:-sweeps/ablation_contr.yaml}
      - --profile
      - ${COPS_PROFILE:-paper}
    environment: *cops-env
    volumes: *cops-volumes
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
    depends_on:
      coordinator:
        condition: service_completed_successfully
    stop_grace_period: 2m  # SIGTERM: the worker records its trial and re-queues it
    restart: on-failure

volumes:
  pgdata:
  mlartifacts:
  runs:
