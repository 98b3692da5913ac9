# 3 to 10 pods on CPU: utilization is measured against the CPU request (1 core, deployment.yaml), so 70 % means
# 0.7 core per pod on average. Needs the resource metrics API (metrics-server or equivalent) in the cluster.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: pedcast
  labels:
    app.kubernetes.io/name: pedcast
    app.kubernetes.io/instance: pedcast
    app.kubernetes.io/component: server
    app.kubernetes.io/part-of: pedcast
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: pedcast
  minReplicas: 3
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Pods
          value: 2
          periodSeconds: 30
    # Scale down slowly: every removed pod drains (up to 25 s) and its gRPC clients reconnect.
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
