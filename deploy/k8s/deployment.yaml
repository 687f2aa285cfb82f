# diar-server pods. Episodes live in one pod's memory; resumable ones move to another pod with the
# same resume key (secret.yaml) and bundles when theirs goes away. See service.yaml,
# docs/operations.md#episodes-and-replicas and #rolling-deploy before scaling or rolling out.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: diar-server
  labels:
    app.kubernetes.io/name: diar-server
spec:
  replicas: 2
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: diar-server
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: diar-server
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
    spec:
      # > DIAR_SHUTDOWN_GRACE (5s) + DIAR_DRAIN_TIMEOUT (20s) from the ConfigMap, with margin.
      terminationGracePeriodSeconds: 40
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        # Group owner of the mounted resume key (mode 0440 below), so that uid 10001 can read it.
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: diar-server
          image: diar-server:0.1.0  # built from deploy/docker/Dockerfile; push it to your registry
          imagePullPolicy: IfNotPresent
          # Settings from the ConfigMap; tokens, if any, from an optional Secret
          # (DIAR_AUTH_TOKEN, DIAR_ADMIN_TOKEN).
          envFrom:
            - configMapRef:
                name: diar-server
            - secretRef:
                name: diar-server-tokens
                optional: true
          env:
            # The resume key, a file from the Secret diar-resume-key (secret.yaml); every replica
            # reads the same one. Required: a pod without it refuses to start.
            - name: DIAR_RESUME_KEY_FILE
              value: /etc/diar/resume/key
          volumeMounts:
            - name: resume-key
              mountPath: /etc/diar/resume
              readOnly: true
          # Models: the image bakes models/ into /models. To serve bundles from a volume instead,
          # add a read-only volumeMount at /models (a PVC or an image volume) and reload each pod
          # after changing it (docs/operations.md#reload).
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9464
          # grpc.health.v1 is NOT_SERVING until every bundle is loaded and warmed up, and from
          # SIGTERM on. Health and reflection need no token, even with --auth-token.
          startupProbe:
            grpc:
              port: 50051
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 150  # up to 5 minutes for model load + warm-up
          readinessProbe:
            grpc:
              port: 50051
              service: diar.v1.PolicyService
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          # No preStop hook: on SIGTERM the server itself turns NOT_SERVING and keeps serving for
          # DIAR_SHUTDOWN_GRACE while the endpoint removal propagates, then drains.
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
      volumes:
        - name: resume-key
          secret:
            secretName: diar-resume-key
            defaultMode: 0440
            items:
              - key: key
                path: key
