# sdm on one Docker host: Redis with an append-only file, API replicas behind an nginx load
# balancer, and `sdm loadtest` under the "loadtest" profile (docs/deployment.md: "Docker
# compose").
#
#   SDM_API_KEYS="admin:<key>,client:<key>" docker compose up -d --build
#   API_REPLICAS=3 SDM_WORKERS=4 SDM_API_KEYS=... docker compose up -d
#   SDM_API_KEYS=... SDM_LOADTEST_API_KEY=<admin key> docker compose --profile loadtest up loadgen
name: sdm

services:
  redis:
    image: redis:7
    # RDB snapshots (the default) plus an append-only file fsynced every second, both in /data.
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD-SHELL", "redis-cli ping | grep -q PONG"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped
    # No published port: only the services of this project reach Redis.

  api:
    build:
      context: .
      target: api
    environment:
      SDM_REDIS_URL: redis://redis:6379/0
      # Required: on 0.0.0.0 the service refuses to start without keys.
      SDM_API_KEYS: '${SDM_API_KEYS:?set SDM_API_KEYS to "admin:<key>,client:<key>"}'
      SDM_WORKERS: ${SDM_WORKERS:-2}  # uvicorn worker processes per replica
      # The other settings of app/settings.py pass through from the shell when set there
      # (not SDM_REDIS_CLUSTER: this Redis is one node).
      SDM_REDIS_TIMEOUT_SECONDS:
      SDM_REDIS_MAX_CONNECTIONS:
      SDM_MODEL_REFRESH_SECONDS:
      SDM_SWEEP_INTERVAL_SECONDS:
      SDM_SWEEP_BATCH:
      SDM_EVENT_RETENTION_SECONDS:
      SDM_EVENT_LOG_MAX_ENTRIES:
      SDM_MAX_BODY_BYTES:
      SDM_MAX_ARMS:
      SDM_MAX_CONTEXT_DIM:
      SDM_MAX_STATES:
      SDM_KEEP_ALIVE_SECONDS:  # 75 s: above nginx's upstream keepalive_timeout (60 s)
      SDM_WORKER_HEALTHCHECK_SECONDS:
      SDM_MAX_LOG_ENTRY_BYTES:
      SDM_MAX_MODEL_NUMBERS:
      SDM_PUBLIC_DOCS:
      SDM_PUBLIC_METRICS:
      SDM_ALLOWED_HOSTS:
      SDM_EVALUATE_MAX_EVENTS:
      SDM_EVALUATE_MIN_EVENTS:
      SDM_EVALUATE_TIMEOUT_SECONDS:
      SDM_PERSONALIZER_POLICY:
      SDM_PERSONALIZER_CONTEXT_DIM:
      SDM_PERSONALIZER_MAX_ACTIONS:
    deploy:
      replicas: ${API_REPLICAS:-1}  # or `docker compose up -d --scale api=N`
    # No published port and no container_name: a fixed host port would make a second replica
    # fail to start. Clients go through `proxy`, the one published port.
    depends_on:
      redis:
        condition: service_healthy
    healthcheck:  # ready = Redis answers (the image's own HEALTHCHECK only checks /healthz)
      test:
        - CMD
        - python
        - -c
        - import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2)
      interval: 5s
      timeout: 3s
      start_period: 30s
      retries: 3
    init: true  # reaps the uvicorn workers and forwards SIGTERM for a graceful stop
    restart: unless-stopped

  # One published port for any number of replicas: nginx re-resolves `api` through Docker's DNS
  # (one address per replica) and spreads requests over them. It needs Compose 2.23.1+ for the
  # inline config and nginx 1.27.3+ for `resolve`.
  proxy:
    image: nginx:1.28-alpine
    configs:
      - source: proxy-conf
        target: /etc/nginx/conf.d/default.conf
    ports:
      - "${API_PORT:-8000}:8000"
    depends_on:
      api:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/healthz"]
      interval: 5s
      timeout: 3s
      retries: 3
    restart: unless-stopped

  # `sdm loadtest` against the proxy, as real clients see the service: it creates fresh policies
  # (admin key), runs the Locust users headless, waits for the default rewards, checks that no
  # reward was lost and writes report.md, report.json and plots to the loadtest-report volume.
  loadgen:
    profiles: ["loadtest"]
    build:
      context: .
      target: loadgen
    environment:
      SDM_LOADTEST_API_KEY: ${SDM_LOADTEST_API_KEY:-}  # an admin key of SDM_API_KEYS
    command:
      - --host
      - http://proxy:8000
      - --redis-url  # read for Redis's CPU time only
      - redis://redis:6379/0
      - --client-key  # the users' key; empty: the admin key
      - ${SDM_LOADTEST_CLIENT_KEY:-}
      - --users
      - ${USERS:-50}
      - --spawn-rate
      - ${SPAWN_RATE:-10}
      - --duration  # seconds
      - ${DURATION:-60}
      - --out
      - /home/sdm/loadtest-report
    volumes:
      - loadtest-report:/home/sdm/loadtest-report
    depends_on:
      proxy:
        condition: service_healthy

configs:
  proxy-conf:
    content: |
      resolver 127.0.0.11 valid=5s ipv6=off;
      upstream sdm_api {
          zone sdm_api 64k;
          server api:8000 resolve;
          keepalive 64;
      }
      server {
          listen 8000;
          # The service enforces SDM_MAX_BODY_BYTES itself, with a problem+json 413.
          client_max_body_size 0;
          location / {
              proxy_pass http://sdm_api;
              proxy_http_version 1.1;
              proxy_set_header Connection "";
              proxy_set_header Host $$host;
              proxy_set_header X-Forwarded-For $$proxy_add_x_forwarded_for;
              # GET /v1/policies/{name}/events streams JSON lines; evaluations may take minutes.
              proxy_buffering off;
              proxy_read_timeout 300s;
          }
      }

volumes:
  redis-data:
  loadtest-report:
