# The volume the datagen shards write to and the merge reads: every pod mounts it, so it
# must be ReadWriteMany (NFS, CephFS, a cloud file store). 5000 frames take ~1.5 GB.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: graspd-data
  labels:
    app.kubernetes.io/name: graspd
    app.kubernetes.io/component: datagen
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 20Gi
