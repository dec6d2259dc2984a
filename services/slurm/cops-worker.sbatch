#!/bin/bash
# cops-sweep workers as a SLURM job array, by hand: each array task runs
# `cops-sweep worker --study NAME` against the shared PostgreSQL storage and the MLflow
# server, claiming WAITING trials until none is left. The study records its spec, profile and
# options, so the nodes need no spec file and no repeated --set. Enqueue once first (on the
# login node), then submit with the study's name:
#   cops-sweep run sweeps/ablation_contr.yaml --profile paper --workers 0
#   COPS_STUDY=ablation_contr@paper sbatch services/slurm/cops-worker.sbatch
# (`cops-sweep run SPEC --launcher slurm --workers 8` does both, through submitit.)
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
# interrupted and re-queues it, and the next worker resumes it from the last checkpoint its
# run stored in MLflow (no file system shared between nodes is needed).
set -euo pipefail

STUDY="${COPS_STUDY:?set COPS_STUDY to the study to join (cops-sweep studies lists them)}"
export COPS_STORAGE="${COPS_STORAGE:-postgresql+psycopg://cops@db.cluster.example:5432/optuna}"
export MLFLOW_TRACKING_URI="${MLFLOW_TRACKING_URI:-http://mlflow.cluster.example:5000}"
# The node's cache of checkpoints and logs (MLflow holds the checkpoints themselves).
export COPS_RUNS_DIR="${COPS_RUNS_DIR:-$HOME/cops-runs}"
if [ -f "$HOME/.config/cops/env" ]; then
    set -a
    . "$HOME/.config/cops/env"
    set +a
fi

srun cops-sweep worker --study "$STUDY"
