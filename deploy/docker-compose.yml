# The service with Prometheus and Grafana on this machine: `docker compose -f deploy/docker-compose.yml up`
# (or podman-compose). Ports bind to loopback only. Grafana: http://127.0.0.1:3000 (dashboard "wrench"), user
# admin, no anonymous access; its password is the secret file grafana/admin_password (not in git: create it
# first, see deploy/README.md).
name: wrench
services:
  wrench:
    build:
      context: ..
      dockerfile: Dockerfile
    image: wrench:0.1.0
    environment:
      WRENCH_REGISTRY: /models
      WRENCH_JOINT_LIMIT_POLICY: flag
    ports:
      - "127.0.0.1:8000:8000"
      - "127.0.0.1:8001:8001"
      - "127.0.0.1:50051:50051"
    healthcheck:
      test: ["CMD", "python3", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2).status != 200)"]
      interval: 10s
      timeout: 3s
      retries: 3
      start_period: 30s
    restart: unless-stopped
  prometheus:
    image: prom/prometheus:v2.53.0
    command: ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.retention.time=7d"]
    volumes:
      - ./prometheus.yml:/etc/prometheus/prometheus.yml:ro
    ports:
      - "127.0.0.1:9090:9090"
    depends_on:
      wrench:
        condition: service_healthy
    restart: unless-stopped
  grafana:
    image: grafana/grafana:11.1.0
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "false"
      GF_USERS_ALLOW_SIGN_UP: "false"
      GF_SECURITY_ADMIN_USER: admin
      GF_SECURITY_ADMIN_PASSWORD__FILE: /run/secrets/grafana_admin_password
    secrets:
      - grafana_admin_password
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboard.json:/var/lib/grafana/dashboards/wrench.json:ro
    ports:
      - "127.0.0.1:3000:3000"
    depends_on:
      - prometheus
    restart: unless-stopped
secrets:
  grafana_admin_password:
    file: ./grafana/admin_password
