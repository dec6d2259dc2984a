# cops-sweep on Kubernetes: a coordinator Job that enqueues the spec once, then a worker Job
# whose `parallelism` pods each run `cops-sweep worker` against the shared PostgreSQL storage
# and the MLflow server (here the compose services' names; point them at yours).
#
# Credentials live in a Secret made from your .env, never in this file:
#   kubectl create secret generic cops-credentials --from-env-file=.env
#   kubectl apply -f services/k8s/coordinator-job.yaml
#   kubectl wait --for=condition=complete job/cops-coordinator
#   kubectl apply -f services/k8s/worker-job.yaml && kubectl logs -f job/cops-worker
#
# A pod that dies mid-trial (preemption, OOM) leaves its trial RUNNING; once its heartbeat is
# stale another worker fails it and re-queues it, and the retry resumes from the last
# checkpoint its run stored in MLflow (the `cops-runs` volume is only a cache).
#
# Devices: the GPU limit below is what the pod sees (the device plugin sets its
# CUDA_VISIBLE_DEVICES), so each worker trains on its own GPU. Threads: the worker sizes them
# to the pod's CPU limit (its cgroup quota), no OMP_NUM_THREADS needed. For DDP trials on 2
# GPUs a pod, set `nvidia.com/gpu: 2` and give the coordinator and the workers the same
# `--set trainer.strategy=ddp --set trainer.devices=2` on the coordinator (the study records
# them; a --set makes the study's name `<spec>@<profile>+<hash>`, which `run` prints).
apiVersion: batch/v1
kind: Job
metadata:
  name: cops-worker
spec:
  # Pods running at once; no `completions`: a work queue, done when the pods exit 0 (a worker
  # exits once nothing is WAITING or RUNNING).
  parallelism: 4
  backoffLimit: 12
  template:
    spec:
      restartPolicy: OnFailure
      terminationGracePeriodSeconds: 120  # SIGTERM: the worker records its trial and re-queues it
      containers:
        - name: worker
          image: cops-worker:latest
          # The study records its spec, profile and options: the image needs no spec file.
          command: ["cops-sweep", "worker", "--study", "ablation_contr@paper"]
          env:
            - name: COPS_STORAGE
              value: postgresql+psycopg://cops@postgres:5432/optuna
            - name: PGPASSWORD
              valueFrom: {secretKeyRef: {name: cops-credentials, key: COPS_DB_PASSWORD}}
            - name: MLFLOW_TRACKING_URI
              value: http://mlflow:5000
            - name: MLFLOW_TRACKING_USERNAME
              value: admin
            - name: MLFLOW_TRACKING_PASSWORD
              valueFrom: {secretKeyRef: {name: cops-credentials, key: MLFLOW_ADMIN_PASSWORD}}
            - name: COPS_RUNS_DIR
              value: /app/cops-runs
          resources:
            requests:
              cpu: "8"
            limits:
              cpu: "8"  # the worker's torch threads: 8 (its cgroup quota)
              nvidia.com/gpu: 1
          volumeMounts:
            - {name: data, mountPath: /app/data}
            - {name: runs, mountPath: /app/cops-runs}
      volumes:
        - name: data  # the dataset at the spec's data.root (data/MS2 under /app)
          persistentVolumeClaim: {claimName: cops-data}
        - name: runs  # a cache of checkpoints and logs; MLflow holds the checkpoints
          persistentVolumeClaim: {claimName: cops-runs}
