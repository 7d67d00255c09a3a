# graspd: two replicas behind nginx (REST and gRPC), Prometheus scraping both, and the Baxter
# simulation client benchmarking through the balancer. Every container is on the host's network
# (network_mode: host), each on its own port: no bridge network, no port mapping.
#
#   docker compose -f docker/compose.yaml up --build -d
#   docker compose -f docker/compose.yaml run --rm sim --scene pile --rounds 20 \
#       --http http://127.0.0.1:8080 --grpc 127.0.0.1:50051
#
# Variables (defaults in brackets): images GRASPD_IMAGE [graspd:server], GRASPD_SIM_IMAGE [graspd:sim],
# NGINX_IMAGE [nginx:1.27-alpine], PROMETHEUS_IMAGE [prom/prometheus:v3.1.0]; the interface the
# replicas, the balancer and Prometheus bind to, GRASPD_BIND_HOST [127.0.0.1: only the balancer faces
# out], BALANCER_HOST [0.0.0.0], PROMETHEUS_HOST [0.0.0.0]; ports GRASPD_1_HTTP_PORT [8001],
# GRASPD_1_GRPC_PORT [50061], GRASPD_2_HTTP_PORT [8002], GRASPD_2_GRPC_PORT [50062],
# BALANCER_HTTP_PORT [8080], BALANCER_GRPC_PORT [50051], PROMETHEUS_PORT [9090]; PROMETHEUS_TARGETS
# [./prometheus/targets: the replicas at the default ports], GRASPD_SIM_OUT [./bench-out: the sim's
# report]. scripts/containers.sh runs this file on other ports with stand-in nginx and Prometheus images.
#
# The balancer's config is docker/nginx/graspd.conf.template, the same file the test suite and
# `graspd bench load` run natively (client/balancer.py). A third replica is a third service here,
# one more `server` line in the balancer's environment and one more target in PROMETHEUS_TARGETS.
name: graspd

x-graspd-env: &graspd-env
  GRASPD_HOST: ${GRASPD_BIND_HOST:-127.0.0.1}
  GRASPD_LOG_FORMAT: json
  GRASPD_LOG_LEVEL: info
  GRASPD_MAX_IN_FLIGHT: "2"
  GRASPD_REQUEST_TIMEOUT_S: "30"
  GRASPD_DRAIN_DELAY_S: "3"
  GRASPD_SHUTDOWN_GRACE_S: "30"

x-graspd: &graspd
  build:
    context: ..
    dockerfile: docker/Dockerfile
    target: server
  image: ${GRASPD_IMAGE:-graspd:server}
  network_mode: host
  user: "10001:10001"
  deploy:
    resources:
      limits:
        cpus: "2"
        memory: 2g
  stop_signal: SIGTERM
  stop_grace_period: 40s
  read_only: true
  tmpfs: [/tmp]
  security_opt: ["no-new-privileges:true"]
  restart: unless-stopped

services:
  graspd-1:
    <<: *graspd
    environment:
      <<: *graspd-env
      GRASPD_HTTP_PORT: ${GRASPD_1_HTTP_PORT:-8001}
      GRASPD_GRPC_PORT: ${GRASPD_1_GRPC_PORT:-50061}

  graspd-2:
    <<: *graspd
    environment:
      <<: *graspd-env
      GRASPD_HTTP_PORT: ${GRASPD_2_HTTP_PORT:-8002}
      GRASPD_GRPC_PORT: ${GRASPD_2_GRPC_PORT:-50062}

  balancer:
    image: ${NGINX_IMAGE:-nginx:1.27-alpine}
    network_mode: host
    depends_on: [graspd-1, graspd-2]
    environment:
      GRASPD_REST_SERVERS: >-
        server 127.0.0.1:${GRASPD_1_HTTP_PORT:-8001} max_fails=1 fail_timeout=5s;
        server 127.0.0.1:${GRASPD_2_HTTP_PORT:-8002} max_fails=1 fail_timeout=5s;
      GRASPD_GRPC_SERVERS: >-
        server 127.0.0.1:${GRASPD_1_GRPC_PORT:-50061} max_fails=1 fail_timeout=5s;
        server 127.0.0.1:${GRASPD_2_GRPC_PORT:-50062} max_fails=1 fail_timeout=5s;
      NGINX_REST_LISTEN: ${BALANCER_HOST:-0.0.0.0}:${BALANCER_HTTP_PORT:-8080}
      NGINX_GRPC_LISTEN: ${BALANCER_HOST:-0.0.0.0}:${BALANCER_GRPC_PORT:-50051}
      NGINX_ACCESS_LOG: /dev/stdout
    volumes:
      - ./nginx/graspd.conf.template:/etc/nginx/templates/graspd.conf.template:ro
    restart: unless-stopped

  prometheus:
    image: ${PROMETHEUS_IMAGE:-prom/prometheus:v3.1.0}
    network_mode: host
    depends_on: [graspd-1, graspd-2]
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
      - --storage.tsdb.retention.time=2d
      - --web.listen-address=${PROMETHEUS_HOST:-0.0.0.0}:${PROMETHEUS_PORT:-9090}
    volumes:
      - ./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - ${PROMETHEUS_TARGETS:-./prometheus/targets}:/etc/prometheus/targets:ro

  sim:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: sim
    image: ${GRASPD_SIM_IMAGE:-graspd:sim}
    network_mode: host
    user: "10001:10001"
    depends_on: [balancer]
    command:
      - --scene=pile
      - --rounds=${GRASPD_SIM_ROUNDS:-10}
      - --seed=0
      - --out=/out/sim
      - --http=http://127.0.0.1:${BALANCER_HTTP_PORT:-8080}
      - --grpc=127.0.0.1:${BALANCER_GRPC_PORT:-50051}
      - --quiet
    read_only: true
    tmpfs: [/tmp]
    volumes:
      - ${GRASPD_SIM_OUT:-./bench-out}:/out
    restart: "no"
