# pedcast: the service's pods. Numbers here are starting points, to be tuned on the target cluster.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: pedcast
  labels:
    app.kubernetes.io/name: pedcast
    app.kubernetes.io/instance: pedcast
    app.kubernetes.io/component: server
    app.kubernetes.io/part-of: pedcast
spec:
  # The HorizontalPodAutoscaler (hpa.yaml) owns the count once it runs; 3 is also its minimum.
  replicas: 3
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: pedcast
      app.kubernetes.io/instance: pedcast
  strategy:
    type: RollingUpdate
    rollingUpdate:
      # Never fewer ready pods than wanted during a rollout: one extra pod comes up (and must pass its
      # readiness probe) before an old one is told to drain.
      maxUnavailable: 0
      maxSurge: 1
  # A new pod counts as available (and the rollout goes on) only after staying ready for one readiness period.
  minReadySeconds: 5
  progressDeadlineSeconds: 300
  template:
    metadata:
      labels:
        app.kubernetes.io/name: pedcast
        app.kubernetes.io/instance: pedcast
        app.kubernetes.io/component: server
        app.kubernetes.io/part-of: pedcast
      annotations:
        # For Prometheus set-ups that discover pods by these (the prometheus-operator uses a PodMonitor instead).
        # With --api-keys-file set, /metrics on the REST port needs a key: then set PEDCAST_METRICS_ADDR
        # (a port of its own, without keys) and scrape that port instead.
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      # pedcast never calls the Kubernetes API.
      automountServiceAccountToken: false
      enableServiceLinks: false
      # Drain arithmetic (SIGTERM -> exit), checked by check.sh (check_manifests.py):
      #   PEDCAST_DRAIN_DELAY_S   5  /readyz 503 and gRPC health NOT_SERVING at once, serving goes on while
      #                              the EndpointSlices (the pod is marked terminating at once), kube-proxy on
      #                              every node, ingress controllers and gRPC clients stop sending to it;
      #   PEDCAST_DRAIN_TIMEOUT_S 20 then the listeners close and requests in flight get up to 20 s to finish;
      #   margin                  10 for the process to exit after that (and for a slow kubelet).
      #   5 + 20 + 10 = 35 = terminationGracePeriodSeconds; past it the kubelet sends SIGKILL.
      # No preStop hook: the process keeps serving through the delay by itself (and the image has no shell or
      # sleep binary; on Kubernetes >= 1.30 a `lifecycle.preStop.sleep` action would be the way to add one).
      terminationGracePeriodSeconds: 35
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      # Spread the replicas over nodes (and zones where the nodes have zone labels). ScheduleAnyway: a soft
      # preference, so that a full node never leaves a surge pod Pending; make the hostname one DoNotSchedule
      # (with nodeTaintsPolicy: Honor) for a hard rule.
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: pedcast
              app.kubernetes.io/instance: pedcast
        - maxSkew: 1
          topologyKey: topology.kubernetes.io/zone
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: pedcast
              app.kubernetes.io/instance: pedcast
      containers:
        - name: pedcast
          # Set the registry and tag for a cluster with `images:` in kustomization.yaml (README.md).
          image: pedcast:latest
          imagePullPolicy: IfNotPresent
          # The image's entrypoint is `pedcast serve`; everything else comes from the environment.
          env:
            - name: PEDCAST_HTTP_ADDR
              value: "0.0.0.0:8080"
            - name: PEDCAST_GRPC_ADDR
              value: "0.0.0.0:50051"
            - name: PEDCAST_LOG_FORMAT
              value: json
            - name: PEDCAST_DRAIN_DELAY_S
              value: "5"
            - name: PEDCAST_DRAIN_TIMEOUT_S
              value: "20"
            # Inference sessions per model = inferences at once; match the CPU limit below.
            - name: PEDCAST_POOL_SIZE
              value: "2"
            - name: PEDCAST_MAX_IN_FLIGHT
              value: "256"
            # gRPC channels through a ClusterIP Service stay on one pod for life; a GOAWAY every ~5 min (±10%)
            # makes them reconnect, so pods added by the autoscaler get their share (README.md, "gRPC").
            - name: PEDCAST_HTTP2_MAX_CONNECTION_AGE_S
              value: "300"
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
            - name: grpc
              containerPort: 50051
              protocol: TCP
          # Starting points: idle RSS is about 122 MB with every shipped model and the costliest legal scenes
          # peaked at 655 MB (docs/operations.md, "Memory"); a container of the image was ready 8.7-9.3 s
          # after `podman run` on 2 cores (make deploy-test).
          resources:
            requests:
              cpu: "1"
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 1Gi
          # Models loading: the REST port is bound at once but answers only once they are loaded, so a probe
          # before then times out. 30 x 2 s = 60 s to become ready before the kubelet restarts the container;
          # liveness and readiness wait for this probe to pass.
          startupProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 30
          # 503 while draining takes the pod out of the Services' endpoints. It also covers gRPC: both follow
          # the same load and drain. (A native probe on the gRPC port would be
          #   readinessProbe: {grpc: {port: 50051}}
          # — a container has one readinessProbe, and /readyz already says the same.)
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
            successThreshold: 1
          # /healthz answers 200 whenever the process serves. 3 x 10 s = 30 s of failures before a restart,
          # longer than the 20 s drain timeout, during which the closed listener fails this probe.
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 3
          securityContext:
            runAsNonRoot: true
            runAsUser: 10001
            runAsGroup: 10001
            readOnlyRootFilesystem: true
            allowPrivilegeEscalation: false
            privileged: false
            capabilities:
              drop:
                - ALL
            seccompProfile:
              type: RuntimeDefault
