# The client-facing Service: gRPC on 50051, Prometheus metrics on 9090.
apiVersion: v1
kind: Service
metadata:
  name: bandit-server
  labels:
    app.kubernetes.io/name: bandit-server
  annotations:
    # Service-level scrape annotations, for Prometheus setups that discover services.
    prometheus.io/scrape: "true"
    prometheus.io/port: "9090"
    prometheus.io/path: /metrics
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: bandit-server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
    - name: metrics
      port: 9090
      targetPort: metrics
      protocol: TCP
      appProtocol: http
---
# Headless Service that governs the StatefulSet (stable DNS name bandit-server-0.bandit-server-headless).
apiVersion: v1
kind: Service
metadata:
  name: bandit-server-headless
  labels:
    app.kubernetes.io/name: bandit-server
spec:
  clusterIP: None
  # DNS records exist while the pod is starting, so its name resolves for debugging.
  publishNotReadyAddresses: true
  selector:
    app.kubernetes.io/name: bandit-server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
    - name: metrics
      port: 9090
      targetPort: metrics
