# A graspd training set generated in shards, one pod per shard (a Kubernetes Indexed Job):
# pod i runs `grasp-datagen --shard i/8`, the scenes an unsharded run would make with
# i == scene % 8, into /data/shards/i of a shared volume. docker/k8s/datagen/merge-job.yaml
# then joins the shards (docs/DEPLOY.md, "Generating data on a cluster"). A pod that dies
# is restarted and resumes: finished objects and scenes are kept.
#   docker build -f docker/Dockerfile.cpu --target training -t graspd:training .
#   kubectl apply -f docker/k8s/datagen/pvc.yaml -f docker/k8s/datagen/job.yaml
apiVersion: batch/v1
kind: Job
metadata:
  name: graspd-datagen
  labels:
    app.kubernetes.io/name: graspd
    app.kubernetes.io/component: datagen
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimit: 16
  template:
    metadata:
      labels:
        app.kubernetes.io/name: graspd
        app.kubernetes.io/component: datagen
    spec:
      restartPolicy: OnFailure
      securityContext:
        runAsNonRoot: true
        fsGroup: 10001
      containers:
        - name: datagen
          image: graspd:training
          # 625 scenes x 8 views = 5000 frames of the 240-object pool (docs/RESULTS.md).
          args:
            - "--out"
            - "/data/shards/$(JOB_COMPLETION_INDEX)"
            - "--split"
            - "train"
            - "--scenes"
            - "625"
            - "--views"
            - "8"
            - "--objects"
            - "240"
            - "--primitives"
            - "80"
            - "--seed"
            - "0"
            - "--workers"
            - "2"
            - "--shard"
            - "$(JOB_COMPLETION_INDEX)/8"
          env:
            # Set by the Job controller; named here so that args can expand it.
            - name: JOB_COMPLETION_INDEX
              valueFrom:
                fieldRef:
                  fieldPath: metadata.annotations['batch.kubernetes.io/job-completion-index']
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
            limits:
              cpu: "2"
              memory: 6Gi
          volumeMounts:
            - name: data
              mountPath: /data
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: graspd-data
