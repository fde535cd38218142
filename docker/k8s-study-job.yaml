# A navfuse study as a Kubernetes Indexed Job: pod k runs shard k of `completions` (navfuse reads
# JOB_COMPLETION_INDEX, and NAVFUSE_SHARD_COUNT, which must equal `completions`). The shards write to
# one shared volume (a ReadWriteMany claim `navfuse-results`); once all have completed, the report Job
# merges them:
#
#   kubectl apply -f docker/k8s-study-job.yaml
#   kubectl wait --for=condition=complete job/navfuse-study --timeout=1h
#   kubectl apply -f docker/k8s-study-report.yaml
#
# The image is the one docker/Dockerfile builds (pushed to your registry as navfuse:latest).
apiVersion: batch/v1
kind: Job
metadata:
  name: navfuse-study
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimit: 16          # a pre-empted pod restarts its shard with --resume
  template:
    spec:
      restartPolicy: OnFailure
      containers:
        - name: study
          image: navfuse:latest
          args: ["study", "--config", "/etc/navfuse/studies/seed-grid.toml",
                 "--out", "/results/seed-grid/shard-$(JOB_COMPLETION_INDEX)", "--jobs", "2", "--resume"]
          env:
            - name: NAVFUSE_SHARD_COUNT
              value: "8"
          resources:
            requests: { cpu: "2", memory: "512Mi" }
            limits: { memory: "1Gi" }
          volumeMounts:
            - { name: results, mountPath: /results }
      volumes:
        - name: results
          persistentVolumeClaim: { claimName: navfuse-results }
