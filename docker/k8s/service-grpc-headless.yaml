# gRPC without a virtual IP: DNS for pedcast-grpc-headless answers every ready pod's address, so a client with
#   target dns:///pedcast-grpc-headless:50051  and  load-balancing policy round_robin
# spreads its calls over all pods (per request, not per connection). Clients re-resolve when a connection
# closes (a draining pod stops accepting and ends its connections after PEDCAST_DRAIN_DELAY_S); a gRPC
# client's DNS resolver does not poll by itself, so new pods are found on the next re-resolution (set a max
# connection age on the client, or accept that new pods fill up as connections churn).
apiVersion: v1
kind: Service
metadata:
  name: pedcast-grpc-headless
  labels:
    app.kubernetes.io/name: pedcast
    app.kubernetes.io/instance: pedcast
    app.kubernetes.io/component: server
    app.kubernetes.io/part-of: pedcast
spec:
  clusterIP: None
  # Only ready pods in DNS (the default, said out loud): a loading or draining pod is not handed out.
  publishNotReadyAddresses: false
  selector:
    app.kubernetes.io/name: pedcast
    app.kubernetes.io/instance: pedcast
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: kubernetes.io/h2c
