#!/bin/bash
# cops-sweep workers as a SLURM job array: each array task runs `cops-sweep worker` against
# the shared PostgreSQL storage and the MLflow server, claiming WAITING trials until none is
# left. Enqueue once first (on the login node):
#   cops-sweep run sweeps/ablation_contr.yaml --profile paper --workers 0
#   sbatch services/slurm/cops-worker.sbatch
#
# Credentials never go in this file or on a command line: PostgreSQL's password comes from
# ~/.pgpass (chmod 600; libpq reads it), MLflow's from MLFLOW_TRACKING_USERNAME/PASSWORD
# in ~/.config/cops/env (chmod 600), sourced below if present.
#SBATCH --job-name=cops-worker
#SBATCH --array=0-7%8
#SBATCH --gres=gpu:1
#SBATCH --cpus-per-task=8
#SBATCH --mem=32G
#SBATCH --time=24:00:00
#SBATCH --signal=TERM@120
#SBATCH --output=cops-worker-%A_%a.log
# --signal: SIGTERM two minutes before the time limit; the worker records its trial as
# interrupted and re-queues it, and the next worker resumes it from its last checkpoint.
set -euo pipefail

SPEC="${COPS_SPEC:-sweeps/ablation_contr.yaml}"
PROFILE="${COPS_PROFILE:-paper}"
export COPS_STORAGE="${COPS_STORAGE:-postgresql+psycopg://cops@db.cluster.example:5432/optuna}"
export MLFLOW_TRACKING_URI="${MLFLOW_TRACKING_URI:-http://mlflow.cluster.example:5000}"
# Checkpoints on a file system every node sees, so that a retry on another node resumes.
export COPS_RUNS_DIR="${COPS_RUNS_DIR:-$HOME/cops-runs}"
if [ -f "$HOME/.config/cops/env" ]; then
    set -a
    . "$HOME/.config/cops/env"
    set +a
fi

srun cops-sweep worker "$SPEC" --profile "$PROFILE"
