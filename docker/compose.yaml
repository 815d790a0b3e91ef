# N lipsync replicas behind nginx (HTTP/1.1 on :8000, gRPC over HTTP/2 on :50051).
#
#   docker compose -f docker/compose.yaml up --build -d            # 3 replicas
#   LIPSYNC_REPLICAS=5 docker compose -f docker/compose.yaml up -d  # or: up -d --scale lipsync=5
#   lipsync-client --url http://localhost:8000 say "Hello there." -o hello.mp4
#   lipsync-client --grpc localhost:50051 say "Hello there." -o hello.mp4
#
# The clone is mounted read-only from ../models/jd3 at /models/jd3 (LIPSYNC_CLONE_DIR overrides the
# host path), over the copy baked into the image. LIPSYNC_IMAGE and LIPSYNC_LB_IMAGE name other
# images (a registry's tag; where nginx:1.27-alpine cannot be pulled, one built from
# docker/nginx.Dockerfile, as .ci/image does).
name: lipsync

services:
  lipsync:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: ${LIPSYNC_IMAGE:-lipsync:0.1.0}
    # No published ports: clients go through the balancer, and replicas would clash on host ports.
    expose:
      - "8000"
      - "50051"
    environment:
      # The speaker id is the clone's directory name under LIPSYNC_MODELS.
      LIPSYNC_MODELS: /models
      LIPSYNC_HOST: 0.0.0.0
      LIPSYNC_PORT: "8000"
      LIPSYNC_GRPC_PORT: "50051"
      LIPSYNC_WORKERS: ${LIPSYNC_WORKERS:-1}
      PYOPENGL_PLATFORM: osmesa
    volumes:
      - type: bind
        source: ${LIPSYNC_CLONE_DIR:-../models/jd3}
        target: /models/jd3
        read_only: true
    read_only: true
    tmpfs:
      - /tmp
    user: "10001:10001"
    # SIGTERM drains requests in flight for LIPSYNC_DRAIN_TIMEOUT (30 s): Docker's default 10 s
    # would kill the process before the drain ends
    stop_grace_period: 40s
    deploy:
      replicas: ${LIPSYNC_REPLICAS:-3}
      resources:
        limits:
          cpus: "2"
          memory: 2g
        reservations:
          cpus: "0.5"
          memory: 512m
    healthcheck:
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=4).status == 200 else 1)"]
      interval: 15s
      timeout: 5s
      start_period: 60s
      retries: 3
    restart: unless-stopped

  lb:
    image: ${LIPSYNC_LB_IMAGE:-nginx:1.27-alpine}
    depends_on:
      lipsync:
        condition: service_healthy
    ports:
      - "${LIPSYNC_HTTP_PORT:-8000}:8000"
      - "${LIPSYNC_GRPC_PORT:-50051}:50051"
    volumes:
      - type: bind
        source: ./nginx.conf
        target: /etc/nginx/nginx.conf
        read_only: true
    read_only: true
    tmpfs:
      - /tmp
      - /var/cache/nginx
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/lb/healthz"]
      interval: 10s
      timeout: 3s
      retries: 3
    restart: unless-stopped
