# Voluntary disruptions (node drains, cluster upgrades) take at most one pedcast pod at a time, whatever the
# replica count the HorizontalPodAutoscaler has set.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: pedcast
  labels:
    app.kubernetes.io/name: pedcast
    app.kubernetes.io/instance: pedcast
    app.kubernetes.io/component: server
    app.kubernetes.io/part-of: pedcast
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: pedcast
      app.kubernetes.io/instance: pedcast
  # A pod that is running but not ready (e.g. stuck loading) may be evicted even when the budget is spent, so it
  # cannot block a node drain (policy/v1 field, GA in Kubernetes 1.31).
  unhealthyPodEvictionPolicy: AlwaysAllow
