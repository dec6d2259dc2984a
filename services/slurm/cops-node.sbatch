#!/bin/bash
# cops-sweep on whole multi-GPU nodes: each job takes one node and runs one worker per GPU
# (or per group of GPUS_PER_TRIAL GPUs, each trial trained on its group with DDP), all
# against the shared PostgreSQL storage and the MLflow server. Each worker joins the study by
# its name (`--study`): the study records the spec, profile and every --set it was enqueued
# with. Enqueue once first (on the login node), then submit with the study's name:
#   cops-sweep run sweeps/benchmark_ms2.yaml --profile paper --workers 0 \
#       --set trainer.precision=bf16-mixed
#   COPS_STUDY='benchmark_ms2@paper+<hash>' sbatch services/slurm/cops-node.sbatch
# (the enqueue prints the study's name). For DDP trials on 2 GPUs each: enqueue with
#   --set trainer.strategy=ddp --set trainer.devices=2   and export GPUS_PER_TRIAL=2.
#
# `--gpu I` indexes the GPUs SLURM gave the job (its CUDA_VISIBLE_DEVICES), so each worker sees
# only its own. Threads: each worker takes the job's cores divided by the workers on the node
# (no OMP_NUM_THREADS needed); `--threads N` would fix them.
# Credentials as in cops-worker.sbatch: ~/.pgpass, and ~/.config/cops/env for MLflow.
#SBATCH --job-name=cops-node
#SBATCH --nodes=1
#SBATCH --ntasks=1
#SBATCH --gres=gpu:4
#SBATCH --cpus-per-task=32
#SBATCH --mem=128G
#SBATCH --time=24:00:00
#SBATCH --signal=B:TERM@120
#SBATCH --output=cops-node-%j.log
# --signal=B:TERM: the batch shell gets SIGTERM two minutes before the limit and passes it to
# its workers; each records its trial as interrupted and re-queues it.
set -euo pipefail

STUDY="${COPS_STUDY:?set COPS_STUDY to the study to join (cops-sweep studies lists them)}"
GPUS_PER_TRIAL="${GPUS_PER_TRIAL:-1}"
export COPS_STORAGE="${COPS_STORAGE:-postgresql+psycopg://cops@db.cluster.example:5432/optuna}"
export MLFLOW_TRACKING_URI="${MLFLOW_TRACKING_URI:-http://mlflow.cluster.example:5000}"
export COPS_RUNS_DIR="${COPS_RUNS_DIR:-$HOME/cops-runs}"
if [ -f "$HOME/.config/cops/env" ]; then
    set -a
    . "$HOME/.config/cops/env"
    set +a
fi

IFS=, read -r -a GPUS <<< "${CUDA_VISIBLE_DEVICES:?no GPUs allocated (--gres=gpu:N)}"
pids=()
for ((i = 0; i < ${#GPUS[@]}; i += GPUS_PER_TRIAL)); do
    group=$(seq -s, "$i" $((i + GPUS_PER_TRIAL - 1)))
    cops-sweep worker --study "$STUDY" --gpu "$group" &
    pids+=($!)
done
trap 'kill -TERM "${pids[@]}" 2>/dev/null || true' TERM
set +e
wait "${pids[@]}"  # a SIGTERM runs the trap and ends this wait early...
wait "${pids[@]}"  # ...so wait again, for the workers to record and re-queue their trials
