# Joins the shards of docker/k8s/datagen/job.yaml into /data/train once every shard is done
# (`kubectl wait --for=condition=complete job/graspd-datagen --timeout=24h` first): the
# dataset an unsharded run would have written, byte for byte; it fails, naming what is
# missing, when a shard is incomplete.
apiVersion: batch/v1
kind: Job
metadata:
  name: graspd-datagen-merge
  labels:
    app.kubernetes.io/name: graspd
    app.kubernetes.io/component: datagen
spec:
  backoffLimit: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: graspd
        app.kubernetes.io/component: datagen
    spec:
      restartPolicy: Never
      securityContext:
        runAsNonRoot: true
        fsGroup: 10001
      containers:
        - name: merge
          image: graspd:training
          args:
            - "merge"
            - "--out"
            - "/data/train"
            - "/data/shards/0"
            - "/data/shards/1"
            - "/data/shards/2"
            - "/data/shards/3"
            - "/data/shards/4"
            - "/data/shards/5"
            - "/data/shards/6"
            - "/data/shards/7"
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
