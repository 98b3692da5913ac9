# gRPC (pedcast.v1.Predictor, grpc.health.v1, reflection) on one virtual IP: pedcast-grpc:50051.
# kube-proxy balances TCP connections, and a gRPC client keeps one HTTP/2 connection for all its calls: each
# client sticks to one pod. Fine for many small clients; for few busy ones use pedcast-grpc-headless
# (service-grpc-headless.yaml) with client-side round_robin, or an L7 proxy / mesh (README.md).
apiVersion: v1
kind: Service
metadata:
  name: pedcast-grpc
  labels:
    app.kubernetes.io/name: pedcast
    app.kubernetes.io/instance: pedcast
    app.kubernetes.io/component: server
    app.kubernetes.io/part-of: pedcast
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: pedcast
    app.kubernetes.io/instance: pedcast
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      # Plaintext HTTP/2 (prior knowledge), for proxies and meshes that read it; TLS (--tls-cert) would be
      # appProtocol: grpc with h2 by ALPN instead.
      appProtocol: kubernetes.io/h2c
