# Merges the shards of docker/k8s-study-job.yaml into one report (apply after that Job completed).
apiVersion: batch/v1
kind: Job
metadata:
  name: navfuse-study-report
spec:
  template:
    spec:
      restartPolicy: OnFailure
      containers:
        - name: report
          image: navfuse:latest
          command: ["sh", "-c"]
          args: ["navfuse report /results/seed-grid/shard-* --out /results/seed-grid/report"]
          volumeMounts:
            - { name: results, mountPath: /results }
      volumes:
        - name: results
          persistentVolumeClaim: { claimName: navfuse-results }
