# A couplingdx fleet on one Docker host: `cd deploy/fleet && docker compose up -d --build`, then the API on
# :8000 (nginx in front of two instances), Grafana on :3000, the Dask dashboard on :8787, MinIO's on :9001.
#   PostgreSQL   the state of both instances: machines, libraries, uploads, batches, jobs (leased), diagnoses
#   MinIO        the uploads (an S3 bucket), so either instance diagnoses any file whichever one received it
#   Dask         the diagnoses and library builds; workers mount the data volume, where the libraries and the
#                instances' verified copies of the uploads are
# Set POSTGRES_PASSWORD, MINIO_ROOT_PASSWORD and COUPLINGDX_API_KEY in .env beside this file (see README,
# "A fleet"). tests/service/test_deploy.py parses this file and the configuration it mounts.
name: couplingdx-fleet

x-build: &build                                # one image for the instances and the Dask processes
  context: ../..
  dockerfile: Dockerfile
  args:
    EXTRAS: postgres,s3,dask

x-couplingdx: &couplingdx
  build: *build
  image: couplingdx-fleet:latest
  restart: unless-stopped
  environment: &couplingdx-env
    COUPLINGDX_DATA_DIR: /data
    COUPLINGDX_CACHE_DIR: /data/cache
    COUPLINGDX_HOST: 0.0.0.0
    COUPLINGDX_PORT: "8000"
    COUPLINGDX_DATABASE_URL: postgresql://couplingdx:${POSTGRES_PASSWORD:-couplingdx}@postgres:5432/couplingdx
    COUPLINGDX_JOB_LEASE_S: "30"
    COUPLINGDX_BLOB_URL: s3://couplingdx/uploads
    COUPLINGDX_S3_ENDPOINT_URL: http://minio:9000
    COUPLINGDX_DASK_ADDRESS: tcp://dask-scheduler:8786
    AWS_ACCESS_KEY_ID: couplingdx
    AWS_SECRET_ACCESS_KEY: ${MINIO_ROOT_PASSWORD:-couplingdx-minio}
    AWS_DEFAULT_REGION: us-east-1
  volumes:
    - fleet-data:/data
  stop_grace_period: 60s
  healthcheck:
    test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=5)"]
    interval: 15s
    timeout: 10s
    retries: 3
    start_period: 600s
  depends_on:
    postgres:
      condition: service_healthy
    minio-init:
      condition: service_completed_successfully
    dask-scheduler:
      condition: service_started

services:
  couplingdx-1:
    <<: *couplingdx
  couplingdx-2:
    <<: *couplingdx

  couplingdx:                                   # the load balancer: clients, Grafana and the CLI use this name
    image: nginx:1.27-alpine
    restart: unless-stopped
    volumes:
      - ./nginx.conf:/etc/nginx/nginx.conf:ro
    ports:
      - "8000:8000"
    depends_on:
      - couplingdx-1
      - couplingdx-2

  postgres:
    image: postgres:16
    restart: unless-stopped
    environment:
      POSTGRES_USER: couplingdx
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-couplingdx}
      POSTGRES_DB: couplingdx
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "couplingdx", "-d", "couplingdx"]
      interval: 5s
      timeout: 5s
      retries: 10

  minio:
    image: minio/minio:RELEASE.2024-11-07T00-52-20Z
    restart: unless-stopped
    command: ["server", "/data", "--console-address", ":9001"]
    environment:
      MINIO_ROOT_USER: couplingdx
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:-couplingdx-minio}
    volumes:
      - minio-data:/data
    ports:
      - "9001:9001"
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 5s
      timeout: 5s
      retries: 10

  minio-init:                                   # creates the uploads bucket once, then exits
    image: minio/mc:RELEASE.2024-11-05T11-29-45Z
    environment:
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:-couplingdx-minio}
    entrypoint: ["sh", "-c", "mc alias set fleet http://minio:9000 couplingdx \"$$MINIO_ROOT_PASSWORD\" && mc mb --ignore-existing fleet/couplingdx"]
    depends_on:
      minio:
        condition: service_healthy

  dask-scheduler:
    build: *build
    image: couplingdx-fleet:latest
    restart: unless-stopped
    entrypoint: ["dask", "scheduler", "--port", "8786", "--dashboard-address", ":8787"]
    ports:
      - "8787:8787"

  dask-worker:                                  # runs couplingdx's own code: the same image
    build: *build
    image: couplingdx-fleet:latest
    restart: unless-stopped
    entrypoint: ["dask", "worker", "tcp://dask-scheduler:8786", "--nworkers", "1", "--nthreads", "1"]
    environment:
      COUPLINGDX_CACHE_DIR: /data/cache
      MPLCONFIGDIR: /tmp/matplotlib
    volumes:
      - fleet-data:/data                        # the libraries and the uploads, at the instances' paths
    deploy:
      replicas: 2
    depends_on:
      - dask-scheduler

  prometheus:
    image: prom/prometheus:v2.55.1
    restart: unless-stopped
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.retention.time=400d
    volumes:
      - ./prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus-data:/prometheus
    ports:
      - "9090:9090"
    depends_on:
      - couplingdx-1
      - couplingdx-2

  grafana:
    image: grafana/grafana:11.3.1
    restart: unless-stopped
    environment:
      GF_INSTALL_PLUGINS: yesoreyeram-infinity-datasource
      GF_AUTH_ANONYMOUS_ENABLED: "false"
      COUPLINGDX_API_KEY: ${COUPLINGDX_API_KEY:-}
    volumes:
      - ../grafana/provisioning:/etc/grafana/provisioning:ro
      - ../grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "3000:3000"
    depends_on:
      - prometheus
      - couplingdx

volumes:
  fleet-data:
  postgres-data:
  minio-data:
  prometheus-data:
  grafana-data:
