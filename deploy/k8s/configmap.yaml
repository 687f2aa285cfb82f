# diar-server settings as DIAR_* variables (envFrom in deployment.yaml). Each is one flag of
# `diar-server --help`; see docs/operations.md#configuration. They override the image's ENV.
# Tokens (DIAR_AUTH_TOKEN, DIAR_ADMIN_TOKEN) belong in a Secret, not here; so does the resume key,
# a file from the Secret diar-resume-key (DIAR_RESUME_KEY_FILE is set in deployment.yaml).
apiVersion: v1
kind: ConfigMap
metadata:
  name: diar-server
  labels:
    app.kubernetes.io/name: diar-server
data:
  # Pods are reached through the Service: listen on every interface (the default is loopback).
  DIAR_ADDR: "0.0.0.0:50051"
  DIAR_METRICS_ADDR: "0.0.0.0:9464"
  DIAR_MODELS: /models
  # The model an empty `model` field selects (the image bakes in all three mazes).
  DIAR_DEFAULT_MODEL: maze2d-umaze
  DIAR_MAX_EPISODES: "1024"
  DIAR_EPISODE_TTL: 10m
  DIAR_MAX_QUEUE: "1024"
  DIAR_MAX_BATCH: "64"
  # Workers and the threads one pass splits over: the container's 2 CPUs, as the server's own
  # defaults would choose (std's available_parallelism reads the cgroup quota); one worker is
  # kept free of re-plans for the steps that only execute their plan (docs/performance.md).
  DIAR_WORKERS: "2"
  DIAR_COMPUTE_THREADS: "2"
  # On SIGTERM: NOT_SERVING for DIAR_SHUTDOWN_GRACE while the endpoint removal propagates, then
  # up to DIAR_DRAIN_TIMEOUT for in-flight calls. terminationGracePeriodSeconds must exceed both.
  DIAR_SHUTDOWN_GRACE: 5s
  DIAR_DRAIN_TIMEOUT: 20s
  # How long a resume token stays valid (checked by the pod that resumes it: node clocks must
  # agree to well under it). Episodes idle or cut off longer than this cannot move any more.
  DIAR_RESUME_TOKEN_TTL: 1h
  DIAR_LOG_FORMAT: json
  DIAR_LOG: info
