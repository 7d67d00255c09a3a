# graspd scaled to N replicas behind nginx (REST on :8080, gRPC on :50051), Prometheus on :9090,
# and the Baxter simulation client benchmarking through the balancer.
#
#   docker compose -f docker/compose.yaml up --build --scale graspd=3
#   docker compose -f docker/compose.yaml run --rm sim --scene pile --rounds 20
#
# The balancer's config is docker/nginx/graspd.conf.template, the same file the test suite
# runs natively in front of two graspd processes on loopback (client/balancer.py).
name: graspd

x-graspd-env: &graspd-env
  GRASPD_LOG_FORMAT: json
  GRASPD_LOG_LEVEL: info
  GRASPD_MAX_IN_FLIGHT: "2"
  GRASPD_REQUEST_TIMEOUT_S: "30"
  GRASPD_DRAIN_DELAY_S: "3"
  GRASPD_SHUTDOWN_GRACE_S: "30"

services:
  graspd:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: server
    image: graspd:server
    environment: *graspd-env
    deploy:
      replicas: ${GRASPD_REPLICAS:-2}
      resources:
        limits:
          cpus: "2"
          memory: 2g
    expose: ["8000", "50051"]
    stop_signal: SIGTERM
    stop_grace_period: 40s
    read_only: true
    tmpfs: [/tmp]
    security_opt: ["no-new-privileges:true"]
    restart: unless-stopped

  balancer:
    image: nginx:1.27-alpine
    depends_on:
      graspd:
        condition: service_healthy
    environment:
      GRASPD_REST_SERVERS: "server graspd:8000 max_fails=1 fail_timeout=5s;"
      GRASPD_GRPC_SERVERS: "server graspd:50051 max_fails=1 fail_timeout=5s;"
      NGINX_REST_LISTEN: "8080"
      NGINX_GRPC_LISTEN: "50051"
      NGINX_ACCESS_LOG: /dev/stdout
    volumes:
      - ./nginx/graspd.conf.template:/etc/nginx/templates/graspd.conf.template:ro
    ports:
      - "8080:8080"
      - "50051:50051"
    restart: unless-stopped

  prometheus:
    image: prom/prometheus:v3.1.0
    depends_on: [graspd]
    command: ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.retention.time=2d"]
    volumes:
      - ./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
    ports:
      - "9090:9090"

  sim:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: sim
    image: graspd:sim
    depends_on:
      balancer:
        condition: service_started
    command: ["--scene", "pile", "--rounds", "10", "--seed", "0", "--out", "/tmp/bench-out/sim",
              "--http", "http://balancer:8080", "--grpc", "balancer:50051", "--quiet"]
    tmpfs: [/tmp]
    restart: "no"
