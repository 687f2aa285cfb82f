# diar-server + Prometheus + Grafana on one host. From the repository root:
#   docker compose -f deploy/compose.yaml up --build
# gRPC on 127.0.0.1:50051, metrics on :9464, Prometheus on :9090, Grafana on :3000
# (anonymous viewer; dashboard "DIAR policy server"). See deploy/README.md.
# First make the resume key (once; the server runs as uid 10001, which must be able to read it):
#   openssl rand -hex 32 > deploy/resume.key
name: diar

services:
  diar-server:
    build:
      context: ..
      dockerfile: deploy/docker/Dockerfile
    image: diar-server:0.1.0
    environment:
      # The image already binds 0.0.0.0; repeated here because the server's default is loopback.
      DIAR_ADDR: 0.0.0.0:50051
      DIAR_METRICS_ADDR: 0.0.0.0:9464
      DIAR_MODELS: /models
      DIAR_DEFAULT_MODEL: maze2d-umaze
      # One worker and one compute thread per CPU (the server's defaults on a 2-CPU host).
      DIAR_WORKERS: "2"
      DIAR_COMPUTE_THREADS: "2"
      DIAR_SHUTDOWN_GRACE: 2s
      DIAR_DRAIN_TIMEOUT: 10s
      # Resumable episodes can outlive a restart of the container: the key file from the secret
      # below (docs/operations.md#resumable-episodes).
      DIAR_RESUME_KEY_FILE: /run/secrets/resume_key
    secrets: [resume_key]
    # To serve your own bundles instead of the baked one (reload: `docker compose kill -s SIGHUP diar-server`):
    # volumes:
    #   - ../models:/models:ro
    ports:
      - "127.0.0.1:50051:50051"
      - "127.0.0.1:9464:9464"
    read_only: true
    stop_grace_period: 20s
    restart: unless-stopped
    networks: [diar]

  prometheus:
    image: prom/prometheus:v2.53.4
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
      - --storage.tsdb.retention.time=7d
    volumes:
      - ./prometheus:/etc/prometheus:ro
      - prometheus-data:/prometheus
    ports:
      - "127.0.0.1:9090:9090"
    depends_on: [diar-server]
    restart: unless-stopped
    networks: [diar]

  grafana:
    image: grafana/grafana:11.6.0
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/diar-dashboard.json
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/diar-dashboard.json:/var/lib/grafana/dashboards/diar-dashboard.json:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "127.0.0.1:3000:3000"
    depends_on: [prometheus]
    restart: unless-stopped
    networks: [diar]

networks:
  diar: {}

secrets:
  # deploy/resume.key: at least 32 bytes, see the top of this file. Keep it out of version control.
  resume_key:
    file: ./resume.key

volumes:
  prometheus-data: {}
  grafana-data: {}
