# REST (POST /v1/predict, /healthz, /readyz, /metrics) inside the cluster: pedcast-http:8080.
apiVersion: v1
kind: Service
metadata:
  name: pedcast-http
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
    - name: http
      port: 8080
      targetPort: http
      protocol: TCP
      appProtocol: http
