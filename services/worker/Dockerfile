# A cops-sweep worker (and the coordinator): cops with the CUDA build of torch.
# Build from the repository root: docker compose build worker
#   (or docker build -f services/worker/Dockerfile .)
FROM python:3.11-slim

# requirements.lock pins the CPU wheel of torch (torch==...+cpu) for laptops and CI; a GPU
# worker installs the same version from PyTorch's CUDA index and the rest from the lock.
ARG TORCH_INDEX=https://download.pytorch.org/whl/cu128
WORKDIR /app
COPY requirements.lock pyproject.toml README.md ./
RUN version="$(sed -n 's/^torch==\([^+]*\).*/\1/p' requirements.lock)" \
    && pip install --no-cache-dir "torch==${version}" --index-url "${TORCH_INDEX}" \
    && grep -v '^torch==' requirements.lock > /tmp/constraints.txt
COPY cops ./cops
COPY sweeps ./sweeps
RUN pip install --no-cache-dir -c /tmp/constraints.txt . \
    && useradd --create-home cops \
    && mkdir -p /app/data /app/cops-runs && chown cops /app/data /app/cops-runs
USER cops
ENV PYTHONUNBUFFERED=1
# docker-compose.yml, services/k8s/ and services/slurm/ give the command: cops-sweep worker SPEC.
CMD ["cops-sweep", "--help"]
