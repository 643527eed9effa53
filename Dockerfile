# couplingdx: the diagnostic service on a slim Python image, as a non-root user, data in a volume.
# Docker cannot run on the project's build machines: tests/service/test_deploy.py checks this file and
# deploy/docker-compose.yml (service + Prometheus + Grafana) by parsing them.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    COUPLINGDX_DATA_DIR=/data \
    COUPLINGDX_CACHE_DIR=/data/cache \
    COUPLINGDX_HOST=0.0.0.0 \
    MPLCONFIGDIR=/tmp/matplotlib

# Optional extras, comma-separated: a fleet (deploy/fleet) builds with postgres,s3,dask.
ARG EXTRAS=""
WORKDIR /app
COPY pyproject.toml README.md ./
COPY simulator ./simulator
COPY diagnostics ./diagnostics
COPY service ./service
RUN python -m pip install ".${EXTRAS:+[$EXTRAS]}" \
    && useradd --create-home --uid 10001 couplingdx \
    && mkdir -p /data && chown couplingdx /data

USER couplingdx
VOLUME ["/data"]
EXPOSE 8000
# Liveness: /healthz answers whatever the service is doing; readiness (/readyz) waits for the paper library.
HEALTHCHECK --interval=30s --timeout=10s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=5)"]
# SIGTERM (docker stop): requests finish, a library build checkpoints; give it up to a minute (-t 60).
STOPSIGNAL SIGTERM
ENTRYPOINT ["couplingdx"]
# API keys are required (the container is not on loopback): docker exec ... couplingdx keys create --name ops
CMD ["serve"]
