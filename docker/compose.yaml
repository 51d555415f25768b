# docker compose -f docker/compose.yaml up --build            CPU server + Prometheus
# docker compose -f docker/compose.yaml --profile cuda up --build graspd-cuda prometheus
# Paths here are relative to this file: the build context is the repository root.
services:
  graspd:
    image: graspd:cpu
    build:
      context: ..
      dockerfile: docker/Dockerfile.cpu
    ports:
      - "50051:50051"
      - "9100:9100"
    environment:
      GRASPD_GRACE_SECONDS: "10"
    healthcheck:
      test: ["CMD", "grasp-client", "health", "--server", "localhost:50051", "--timeout", "3"]
      interval: 15s
      timeout: 5s
      start_period: 120s
      retries: 3
    # Docker sends SIGKILL 10 s after SIGTERM by default, exactly the drain's grace period.
    stop_grace_period: 20s

  graspd-cuda:
    profiles: ["cuda"]
    image: graspd:cuda
    build:
      context: ..
      dockerfile: docker/Dockerfile.cuda
    # Other host ports, so that it can run beside the CPU server for comparisons.
    ports:
      - "50052:50051"
      - "9101:9100"
    environment:
      GRASPD_DEVICE: cuda
      GRASPD_GRACE_SECONDS: "10"
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: ["gpu"]
    healthcheck:
      test: ["CMD", "grasp-client", "health", "--server", "localhost:50051", "--timeout", "3"]
      interval: 15s
      timeout: 5s
      start_period: 120s
      retries: 3
    stop_grace_period: 20s

  prometheus:
    image: prom/prometheus:v3.1.0
    ports:
      - "9090:9090"
    volumes:
      - ./prometheus.yml:/etc/prometheus/prometheus.yml:ro
