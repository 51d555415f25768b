# Headless: DNS returns every ready pod's IP, and clients balance across them with gRPC's
# round_robin. A ClusterIP would balance TCP connections, and a gRPC client keeps one
# HTTP/2 connection, so each client would stay pinned to one pod.
apiVersion: v1
kind: Service
metadata:
  name: graspd
  labels:
    app.kubernetes.io/name: graspd
    app.kubernetes.io/component: grasp-server
  annotations:
    prometheus.io/scrape: "true"
    prometheus.io/port: "9100"
    prometheus.io/path: /metrics
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: graspd
    app.kubernetes.io/component: grasp-server
  ports:
    # A headless Service does no port mapping: clients dial the pod's own port.
    - name: grpc
      port: 50051
      targetPort: 50051
    - name: metrics
      port: 9100
      targetPort: 9100
