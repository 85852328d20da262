# gazeline on Kubernetes: Indexed Jobs for the sharded steps, plain Jobs for the merges.
# The four Jobs run one after the other (a Job cannot wait for another): `run.sh` applies each
# and waits for it to complete. Every pod mounts the same ReadWriteMany volume at /data with
# /data/sessions in it; outputs go to /data/work. Replace the image with one that has
# /usr/local/bin/gazeline (e.g. built from the repository with `cargo build --release`).
#
# The shard index comes from JOB_COMPLETION_INDEX (set by Kubernetes in Indexed Jobs) and the
# count from GAZELINE_SHARD_COUNT, which must equal .spec.completions. A failed index is retried
# alone (backoffLimitPerIndex); its output folder is rewritten with the same bytes.
apiVersion: batch/v1
kind: Job
metadata:
  name: gazeline-ingest
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: ingest
          image: gazeline:latest
          command: ["/bin/sh", "-c"]
          args:
            - gazeline -q ingest /data/sessions --out /data/work/shards/ingest/$JOB_COMPLETION_INDEX --shard auto --jobs 1
          env:
            - {name: GAZELINE_SHARD_COUNT, value: "4"}
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {memory: 2Gi}
          volumeMounts: [{name: data, mountPath: /data}]
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: gazeline-data}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: gazeline-merge
spec:
  backoffLimit: 1
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: gazeline:latest
          command: ["/bin/sh", "-c"]
          args:
            - gazeline -q merge /data/work/dataset /data/work/shards/ingest/0 /data/work/shards/ingest/1 /data/work/shards/ingest/2 /data/work/shards/ingest/3
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {memory: 2Gi}
          volumeMounts: [{name: data, mountPath: /data}]
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: gazeline-data}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: gazeline-export
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: export
          image: gazeline:latest
          command: ["/bin/sh", "-c"]
          args:
            - gazeline -q export /data/work/dataset --format lerobot-v3 --out /data/work/shards/export/$JOB_COMPLETION_INDEX --shard auto
          env:
            - {name: GAZELINE_SHARD_COUNT, value: "4"}
            - {name: RAYON_NUM_THREADS, value: "1"}
          resources:
            requests: {cpu: "1", memory: 4Gi}
            limits: {memory: 4Gi}
          volumeMounts: [{name: data, mountPath: /data}]
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: gazeline-data}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: gazeline-export-merge
spec:
  backoffLimit: 1
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: export-merge
          image: gazeline:latest
          command: ["/bin/sh", "-c"]
          args:
            - gazeline -q merge /data/work/export /data/work/shards/export/0 /data/work/shards/export/1 /data/work/shards/export/2 /data/work/shards/export/3
          resources:
            requests: {cpu: "1", memory: 4Gi}
            limits: {memory: 4Gi}
          volumeMounts: [{name: data, mountPath: /data}]
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: gazeline-data}
