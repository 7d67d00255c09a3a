#!/usr/bin/env bash
# The images and the compose topology for real, with podman (no Docker engine, no registry needed).
#
#   scripts/containers.sh [STEP ...]     steps: base build run compose kube down (default: all of them, in order)
#                                        faults: the replica-death runs (not in the default round trip)
#
# base     a Debian bookworm base with Python 3.11 from debootstrap, imported as localhost/debian-py:bookworm
# build    graspd:server and graspd:sim on that base (PYTHON_IMAGE), the nginx and Prometheus stand-ins
#          (Debian's nginx-light and prometheus packages); image sizes and what takes the space
# run      graspd:server read-only as uid 10001, host network on loopback: time to ready, a plan over REST
#          and over gRPC
# compose  docker/compose.yaml with podman-compose: 2 replicas + nginx + Prometheus, host network on
#          loopback ports; a short sim benchmark (graspd:sim) through the balancer; Prometheus must have
#          scraped both replicas
# kube     `podman kube play` of docker/k8s/deployment.yaml's pod spec, host network: probes and env
# faults   the compose topology under load (graspd bench load --external): one replica SIGKILLed, then one
#          stopped with `podman stop` (graceful drain); requests/s at 1 and 2 replicas
# down     removes every container and pod this script started
#
# Everything listens on 127.0.0.1 only and every wait is bounded. Install what it needs with
# `scripts/bootstrap.sh containers` (podman, runc, debootstrap, catatonit, podman-compose) and `dev` (the
# client). A step that fails takes down whatever the script started (its logs are in the output folder).
# Environment: GRASPD_CONTAINERS_OUT (reports, default bench-out/containers), GRASPD_PODMAN_STORAGE
# (a separate image store, e.g. an empty folder to time a build from nothing), GRASPD_PORT_BASE
# (default 18100: the ports used are PORT_BASE .. PORT_BASE+99), PYTHON (the client's python,
# default .venv/bin/python), GRASPD_SIM_ROUNDS (default 2), GRASPD_FAULT_DURATION_S (default 20),
# GRASPD_FAULT_LOAD (default 0.8), GRASPD_FAULT_RETRIES (default 50).
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$(pwd)

OUT=${GRASPD_CONTAINERS_OUT:-bench-out/containers}
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
WORK="$OUT/work"
mkdir -p "$WORK"
PYTHON=${PYTHON:-.venv/bin/python}
BASE_IMAGE=localhost/debian-py:bookworm
SERVER_IMAGE=localhost/graspd:server
SIM_IMAGE=localhost/graspd:sim
NGINX_STANDIN=localhost/graspd-nginx:bookworm
PROMETHEUS_STANDIN=localhost/graspd-prometheus:bookworm
SIM_ROUNDS=${GRASPD_SIM_ROUNDS:-2}
FAULT_DURATION_S=${GRASPD_FAULT_DURATION_S:-20}
# The fault runs' offered load, x the 1-replica rate: below 1 the survivor alone can carry it, so a
# failed request is a fault the failover did not hide. At 0.9 x the 2-replica rate (the old setting:
# 1.1-1.2 x the survivor's rate here) the survivor was overloaded by design, and the clients' retries
# ran out in two of the last three runs (12 and 31 requests failed).
FAULT_LOAD=${GRASPD_FAULT_LOAD:-0.8}
FAULT_RETRIES=${GRASPD_FAULT_RETRIES:-50}  # client retries in the fault runs (0: see what is lost without them)

# This VM refuses crun and ulimit changes: runc, and no default ulimits.
export CONTAINERS_CONF="$REPO/docker/podman/containers.conf"
if [ -n "${GRASPD_PODMAN_STORAGE:-}" ]; then
  mkdir -p "$GRASPD_PODMAN_STORAGE"
  cat > "$WORK/storage.conf" <<EOF
[storage]
driver = "overlay"
graphroot = "$GRASPD_PODMAN_STORAGE/graph"
runroot = "$GRASPD_PODMAN_STORAGE/run"
EOF
  export CONTAINERS_STORAGE_CONF="$WORK/storage.conf"
fi
podman() { command podman --runtime runc "$@"; }

# Ports, all on 127.0.0.1.
PB=${GRASPD_PORT_BASE:-18100}
SINGLE_HTTP=$((PB + 0)); SINGLE_GRPC=$((PB + 1))
export GRASPD_1_HTTP_PORT=$((PB + 10)) GRASPD_1_GRPC_PORT=$((PB + 11))
export GRASPD_2_HTTP_PORT=$((PB + 20)) GRASPD_2_GRPC_PORT=$((PB + 21))
export BALANCER_HTTP_PORT=$((PB + 30)) BALANCER_GRPC_PORT=$((PB + 31))
export PROMETHEUS_PORT=$((PB + 40))
KUBE_HTTP=$((PB + 50)); KUBE_GRPC=$((PB + 51))
export GRASPD_BIND_HOST=127.0.0.1 BALANCER_HOST=127.0.0.1 PROMETHEUS_HOST=127.0.0.1
export GRASPD_IMAGE=$SERVER_IMAGE GRASPD_SIM_IMAGE=$SIM_IMAGE
export NGINX_IMAGE=$NGINX_STANDIN PROMETHEUS_IMAGE=$PROMETHEUS_STANDIN
export PROMETHEUS_TARGETS="$WORK/prometheus-targets"
export GRASPD_SIM_OUT="$WORK/sim"
COMPOSE=("${PODMAN_COMPOSE:-.venv/bin/podman-compose}" -f docker/compose.yaml -p graspd-ct)

log() { printf '[containers %s] %s\n' "$(date -u +%H:%M:%S)" "$*" | tee -a "$OUT/containers.log" >&2; }
fail() { log "FAILED: $*"; exit 1; }
now() { date +%s.%N; }
since() { "$PYTHON" -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.1f}')" "$1" "$(now)"; }

port_free() { ! (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }
check_ports_free() {
  local port
  for port in "$@"; do port_free "$port" || fail "127.0.0.1:$port is in use (set GRASPD_PORT_BASE to move every port)"; done
}

# wait_ready URL SECONDS: until GET URL answers 200, at most SECONDS.
wait_ready() {
  local url=$1 limit=$2 start
  start=$(date +%s)
  until curl -sf -o /dev/null --max-time 2 "$url"; do
    [ $(($(date +%s) - start)) -lt "$limit" ] || return 1
    sleep 0.5
  done
}

step_base() {
  if podman image exists "$BASE_IMAGE"; then
    log "base: $BASE_IMAGE exists"
    return
  fi
  local rootfs="$WORK/rootfs" t0
  t0=$(now)
  rm -rf "$rootfs"
  log "base: debootstrap bookworm (minbase + python3, venv, pip, ca-certificates)"
  nice -n 10 debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates \
    bookworm "$rootfs" > "$WORK/debootstrap.log" 2>&1 || fail "debootstrap (see $WORK/debootstrap.log)"
  ln -sf python3 "$rootfs/usr/bin/python"
  # Nothing in the images reads the downloaded packages, the package lists, docs or translations.
  rm -rf "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/lib/apt/lists/* "$rootfs"/usr/share/doc/* \
    "$rootfs"/usr/share/man/* "$rootfs"/usr/share/locale/* "$rootfs"/usr/share/info/*
  tar -C "$rootfs" -c . | podman import - "$BASE_IMAGE" > /dev/null
  rm -rf "$rootfs"
  log "base: $BASE_IMAGE imported in $(since "$t0") s"
}

build() { # build TAG DOCKERFILE [ARGS...]
  local tag=$1 file=$2 t0
  shift 2
  t0=$(now)
  log "build: $tag ($file $*)"
  # --network host: the build's pip and apt reach the registries as the host does; the host's CA bundle
  # so that pip trusts what the host trusts. --format docker keeps HEALTHCHECK and STOPSIGNAL.
  nice -n 10 podman build --network host --format docker -v /etc/ssl/certs:/etc/ssl/certs:ro \
    -f "$file" -t "$tag" "$@" . > "$WORK/build-${tag##*/}.log" 2>&1 \
    || { tail -30 "$WORK/build-${tag##*/}.log" >&2; fail "build $tag (see $WORK/build-${tag##*/}.log)"; }
  log "build: $tag in $(since "$t0") s"
}

step_build() {
  build "$SERVER_IMAGE" docker/Dockerfile --target server --build-arg PYTHON_IMAGE="$BASE_IMAGE"
  build "$SIM_IMAGE" docker/Dockerfile --target sim --build-arg PYTHON_IMAGE="$BASE_IMAGE"
  build "$NGINX_STANDIN" docker/standins/nginx.Dockerfile --build-arg BASE_IMAGE="$BASE_IMAGE"
  build "$PROMETHEUS_STANDIN" docker/standins/prometheus.Dockerfile --build-arg BASE_IMAGE="$BASE_IMAGE"
  {
    echo "## images"
    podman image ls --format '{{.Repository}}:{{.Tag}} {{.Size}}' \
      | grep -E 'debian-py|graspd' | sort
    echo
    echo "## graspd:server: what takes the space (du -sh, MB)"
    podman run --rm --network none --entrypoint /bin/sh "$SERVER_IMAGE" -c \
      'du -sm / --exclude=/proc --exclude=/sys --exclude=/dev 2>/dev/null | tail -1;
       du -sm /opt/graspd /usr/lib /usr/share /var /app/models 2>/dev/null;
       cd /opt/graspd/lib/python3.11/site-packages && du -sm -- * | sort -rn | head -15'
  } > "$OUT/images.txt"
  cat "$OUT/images.txt" >&2
}

scene_file() {
  [ -f "$WORK/scene.npy" ] || "$PYTHON" -c "import sys, numpy as np; from service.scenes import synthetic as s
np.save(sys.argv[1], s.render_point_cloud(s.standard_scene(0)).points_world)" "$WORK/scene.npy"
  echo "$WORK/scene.npy"
}

# plan_both HTTP_URL GRPC_TARGET LABEL: one plan over each transport with the project's client.
plan_both() {
  local scene target
  scene=$(scene_file)
  for target in "$1" "$2"; do
    "$PYTHON" -m client.cli plan "$scene" --server "$target" --top 3 --json "$WORK/plan.json" --retries 0 \
      > "$WORK/plan.txt" 2>&1 || { cat "$WORK/plan.txt" >&2; fail "$3: plan through $target"; }
    log "$3: plan through $target: $("$PYTHON" -c "import json, sys; r = json.load(open(sys.argv[1]))
print(f\"{len(r['grasps'])} grasps, {len(r['objects'])} objects, best score {r['grasps'][0]['score']:.3f}\")" \
    "$WORK/plan.json")"
  done
}

step_run() {
  check_ports_free "$SINGLE_HTTP" "$SINGLE_GRPC"
  podman rm -f graspd-single > /dev/null 2>&1 || true
  local t0
  t0=$(now)
  podman run -d --pull never --name graspd-single --network host --read-only --tmpfs /tmp --user 10001:10001 \
    --security-opt no-new-privileges -e GRASPD_HOST=127.0.0.1 -e GRASPD_HTTP_PORT="$SINGLE_HTTP" \
    -e GRASPD_GRPC_PORT="$SINGLE_GRPC" "$SERVER_IMAGE" > /dev/null 2> "$WORK/run.err" \
    || { grep -v 'systemd connection' "$WORK/run.err" >&2; fail "run: podman run $SERVER_IMAGE"; }
  wait_ready "http://127.0.0.1:$SINGLE_HTTP/readyz" 120 \
    || { podman logs --tail 30 graspd-single >&2; fail "run: not ready within 120 s"; }
  log "run: ready $(since "$t0") s after podman run"
  local user root
  user=$(podman exec graspd-single id -u)
  root=$(podman inspect graspd-single --format '{{.HostConfig.ReadonlyRootfs}}')
  [ "$user" = 10001 ] || fail "run: the server runs as uid $user, not 10001"
  [ "$root" = true ] || fail "run: the root file system is not read-only"
  podman exec graspd-single sh -c 'touch /app/x' 2> /dev/null && fail "run: /app is writable"
  log "run: uid $user, read-only root ($root)"
  plan_both "http://127.0.0.1:$SINGLE_HTTP" "127.0.0.1:$SINGLE_GRPC" run
  podman stop -t 40 graspd-single > /dev/null
  local code
  code=$(podman inspect graspd-single --format '{{.State.ExitCode}}')
  [ "$code" = 0 ] || fail "run: exit code $code after podman stop (SIGTERM)"
  log "run: podman stop: exit code $code"
  podman rm graspd-single > /dev/null
}

write_prometheus_targets() {
  mkdir -p "$PROMETHEUS_TARGETS"
  printf '[{"targets": ["127.0.0.1:%s", "127.0.0.1:%s"], "labels": {"service": "graspd"}}]\n' \
    "$GRASPD_1_HTTP_PORT" "$GRASPD_2_HTTP_PORT" > "$PROMETHEUS_TARGETS/graspd.json"
}

# The topology up (replicas ready, balancer and Prometheus answering), without the sim client.
compose_up() {
  check_ports_free "$GRASPD_1_HTTP_PORT" "$GRASPD_1_GRPC_PORT" "$GRASPD_2_HTTP_PORT" "$GRASPD_2_GRPC_PORT" \
    "$BALANCER_HTTP_PORT" "$BALANCER_GRPC_PORT" "$PROMETHEUS_PORT"
  write_prometheus_targets
  local t0 port
  t0=$(now)
  "${COMPOSE[@]}" up -d graspd-1 graspd-2 balancer prometheus > "$WORK/compose-up.log" 2>&1 \
    || { tail -30 "$WORK/compose-up.log" >&2; fail "compose up"; }
  for port in "$GRASPD_1_HTTP_PORT" "$GRASPD_2_HTTP_PORT" "$BALANCER_HTTP_PORT"; do
    wait_ready "http://127.0.0.1:$port/readyz" 120 || { compose_logs; fail "compose: 127.0.0.1:$port/readyz not ready in 120 s"; }
  done
  wait_ready "http://127.0.0.1:$PROMETHEUS_PORT/-/ready" 60 || { compose_logs; fail "compose: Prometheus not ready"; }
  log "compose: 2 replicas ready behind the balancer, Prometheus up, $(since "$t0") s after compose up"
}

compose_logs() {
  local c
  for c in graspd-ct_graspd-1_1 graspd-ct_graspd-2_1 graspd-ct_balancer_1 graspd-ct_prometheus_1; do
    echo "--- $c" >&2
    podman logs --tail 15 "$c" >&2 2> /dev/null || true
  done
}

step_compose() {
  compose_up
  podman ps --filter name=graspd-ct --format '{{.Names}} {{.Image}} {{.Status}}' | tee -a "$OUT/containers.log" >&2
  plan_both "http://127.0.0.1:$BALANCER_HTTP_PORT" "127.0.0.1:$BALANCER_GRPC_PORT" "compose (balancer)"

  # The sim client, in its own container, benchmarking through the balancer.
  rm -rf "$GRASPD_SIM_OUT" && mkdir -p "$GRASPD_SIM_OUT" && chmod 0777 "$GRASPD_SIM_OUT"
  local t0
  t0=$(now)
  GRASPD_SIM_ROUNDS=$SIM_ROUNDS timeout 900 "${COMPOSE[@]}" run --rm --no-deps sim > "$WORK/sim.log" 2>&1 \
    || { tail -30 "$WORK/sim.log" >&2; fail "compose: the sim benchmark through the balancer"; }
  [ -f "$GRASPD_SIM_OUT/sim/summary.md" ] || fail "compose: the sim wrote no summary.md"
  cp "$GRASPD_SIM_OUT/sim/summary.md" "$OUT/sim-summary.md"
  log "compose: sim pile, $SIM_ROUNDS rounds per planner through the balancer in $(since "$t0") s (sim-summary.md)"

  # Prometheus must have scraped both replicas (its scrape interval is 5 s).
  local start targets
  start=$(date +%s)
  while :; do
    targets=$(curl -sf --max-time 5 "http://127.0.0.1:$PROMETHEUS_PORT/api/v1/targets" || true)
    echo "$targets" > "$OUT/prometheus-targets.json"
    "$PYTHON" - "$OUT/prometheus-targets.json" "$GRASPD_1_HTTP_PORT" "$GRASPD_2_HTTP_PORT" <<'EOF' && break
import json, sys
path, *ports = sys.argv[1:]
try:
    active = json.load(open(path))["data"]["activeTargets"]
except (ValueError, KeyError):
    sys.exit(1)
up = {t["labels"]["instance"]: t["health"] for t in active if t["labels"].get("job") == "graspd"}
print("prometheus targets:", up, file=sys.stderr)
sys.exit(0 if all(up.get(f"127.0.0.1:{p}") == "up" for p in ports) else 1)
EOF
    [ $(($(date +%s) - start)) -lt 60 ] || fail "compose: Prometheus has not scraped both replicas in 60 s"
    sleep 2
  done
  local scraped
  scraped=$(curl -sf --max-time 5 "http://127.0.0.1:$PROMETHEUS_PORT/api/v1/query" \
    --data-urlencode 'query=sum by (instance) (graspd_requests_total{status="OK"})')
  echo "$scraped" > "$OUT/prometheus-plans.json"
  log "compose: Prometheus targets up: both replicas; plans served per replica as scraped: $("$PYTHON" -c "import json, sys
r = json.load(open(sys.argv[1]))['data']['result']
print(', '.join(f\"{x['metric']['instance']}={float(x['value'][1]):g}\" for x in r))" "$OUT/prometheus-plans.json")"
  "${COMPOSE[@]}" down -t 45 > "$WORK/compose-down.log" 2>&1 || fail "compose down"
  log "compose: down"
}

# Replica death under load, in containers: graspd bench load --external against the compose topology.
step_faults() {
  compose_up
  local victim=graspd-ct_graspd-2_1 pm="podman --runtime runc" t0
  t0=$(now)
  "$PYTHON" -m client.cli bench load --external --out "$WORK/faults" --duration-s "$FAULT_DURATION_S" \
    --max-in-flight 2 --retries "$FAULT_RETRIES" --fault-load "$FAULT_LOAD" \
    --http "http://127.0.0.1:$BALANCER_HTTP_PORT" --grpc "127.0.0.1:$BALANCER_GRPC_PORT" \
    --one-replica-command "$pm stop -t 40 $victim" --restore-command "$pm start $victim" \
    --ready-url "http://127.0.0.1:$GRASPD_2_HTTP_PORT/readyz" \
    --fault "sigkill=$pm kill --signal KILL $victim" --fault "stop=$pm stop -t 40 $victim" \
    --access-log-command "$pm logs graspd-ct_balancer_1" \
    --dead-upstreams "127.0.0.1:$GRASPD_2_HTTP_PORT,127.0.0.1:$GRASPD_2_GRPC_PORT" \
    > "$WORK/faults.log" 2>&1 || { tail -40 "$WORK/faults.log" >&2; fail "faults: graspd bench load --external"; }
  cp "$WORK/faults/load.json" "$OUT/faults.json"
  cp "$WORK/faults/load.md" "$OUT/faults.md"
  cat "$OUT/faults.md" >&2
  "$PYTHON" - "$OUT/faults.json" <<'EOF' | tee -a "$OUT/containers.log" >&2
import json, sys
r = json.load(open(sys.argv[1]))
s = r["sustained"]
print(f"faults: ok/s at 1 replica {s['1']['ok_per_s']:.2f}, at 2 {s['2']['ok_per_s']:.2f}, ratio {r['ratio_2_to_1']:.2f}")
for name, run in r["faults"].items():
    f = run["fault"]
    print(f"faults: {name}: {f['requests']} requests, {f['client_visible_failures']} failed, {f['retried']} retried, "
          f"balancer stopped sending to the victim {f['balancer_stopped_sending_s_after_kill']:.2f} s after it")
EOF
  log "faults: $(since "$t0") s"
  "${COMPOSE[@]}" down -t 45 > "$WORK/compose-down.log" 2>&1 || fail "compose down"
}

# docker/k8s/deployment.yaml as podman kube play runs it here: one replica, the local image, on the
# host's network, on loopback ports. Everything else in the pod spec (env, probes, security context, volumes) is the manifest's own.
kube_manifest() {
  "$PYTHON" - docker/k8s/deployment.yaml "$SERVER_IMAGE" "$KUBE_HTTP" "$KUBE_GRPC" > "$WORK/kube-deployment.yaml" <<'EOF'
import sys, yaml
path, image, http_port, grpc_port = sys.argv[1:]
deployment = yaml.safe_load(open(path))
deployment["metadata"]["name"] = "graspd-kube"
deployment["spec"]["replicas"] = 1
pod = deployment["spec"]["template"]["spec"]
pod["hostNetwork"] = True
(container,) = pod["containers"]
container["image"] = image
container["imagePullPolicy"] = "Never"
# A pod on the host's network cannot declare container ports (podman: "PortMappings can only be used
# with Bridge or slirp4netns networking"): the probes get the port numbers their names stood for.
ports = {"http": int(http_port), "grpc": int(grpc_port)}
del container["ports"]
for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
    get = container[probe]["httpGet"]
    get["port"] = ports[get["port"]]
container["env"] += [
    {"name": "GRASPD_HOST", "value": "127.0.0.1"},
    {"name": "GRASPD_HTTP_PORT", "value": http_port},
    {"name": "GRASPD_GRPC_PORT", "value": grpc_port},
]
yaml.safe_dump(deployment, sys.stdout, sort_keys=False)
EOF
}

step_kube() {
  check_ports_free "$KUBE_HTTP" "$KUBE_GRPC"
  kube_manifest
  podman kube down "$WORK/kube-deployment.yaml" > /dev/null 2>&1 || true
  local t0
  t0=$(now)
  podman kube play --network host "$WORK/kube-deployment.yaml" > "$WORK/kube-play.log" 2>&1 \
    || { cat "$WORK/kube-play.log" >&2; fail "kube play"; }
  grep -v 'systemd connection' "$WORK/kube-play.log" | sed 's/^/  /' | tee -a "$OUT/containers.log" >&2
  wait_ready "http://127.0.0.1:$KUBE_HTTP/readyz" 120 || fail "kube: not ready within 120 s"
  log "kube: ready $(since "$t0") s after kube play"
  local ctr
  ctr=$(podman ps --filter name=graspd-kube-pod --format '{{.Names}}' | grep -e '-graspd$' || true)
  [ -n "$ctr" ] || fail "kube: no graspd container in the pod"
  podman inspect "$ctr" > "$WORK/kube-inspect.json"
  "$PYTHON" - "$WORK/kube-inspect.json" <<'EOF' | tee -a "$OUT/containers.log" >&2
import json, sys
(c,) = json.load(open(sys.argv[1]))
config, host = c["Config"], c["HostConfig"]
env = sorted(e for e in config["Env"] if e.startswith("GRASPD_"))
print(f"kube: container {c['Name']} in pod {c.get('Pod', '')[:12]}: user {config.get('User')}, "
      f"read-only root {host.get('ReadonlyRootfs')}, network {host.get('NetworkMode')}, "
      f"privileges escalation blocked {'no-new-privileges' in ' '.join(host.get('SecurityOpt') or [])}, "
      f"capabilities dropped {host.get('CapDrop')}")
print(f"kube: env {env}")
print(f"kube: healthcheck (from the probes) {json.dumps(config.get('Healthcheck'))}")
EOF
  # podman turns the liveness probe into a healthcheck command (readiness and startup probes it does not
  # run): say whether that command works in the image.
  if podman healthcheck run "$ctr" > "$WORK/kube-healthcheck.log" 2>&1; then
    log "kube: podman healthcheck run (the liveness probe): healthy"
  else
    log "kube: podman healthcheck run (the liveness probe): $(grep -v 'systemd connection' "$WORK/kube-healthcheck.log" | tail -1)"
  fi
  plan_both "http://127.0.0.1:$KUBE_HTTP" "127.0.0.1:$KUBE_GRPC" kube
  podman kube down "$WORK/kube-deployment.yaml" > "$WORK/kube-down.log" 2>&1 || fail "kube down"
  log "kube: down"
}

step_down() {
  "${COMPOSE[@]}" down -t 10 > "$WORK/compose-down.log" 2>&1 || true
  [ -f "$WORK/kube-deployment.yaml" ] && podman kube down "$WORK/kube-deployment.yaml" > /dev/null 2>&1 || true
  podman rm -f -t 10 graspd-single > /dev/null 2>&1 || true
  log "down: removed the containers and pods"
}

# On failure, leave nothing running: the next run would find its ports taken.
cleanup_on_failure() {
  local rc=$?
  [ "$rc" -eq 0 ] || step_down > /dev/null 2>&1 || true
  exit "$rc"
}

main() {
  local steps=("$@")
  [ ${#steps[@]} -gt 0 ] || steps=(base build run compose kube down)
  local s
  for s in "${steps[@]}"; do
    case "$s" in
      base | build | run | compose | kube | faults | down) ;;
      *) echo "unknown step '$s' (base build run compose kube faults down)" >&2; exit 2 ;;
    esac
  done
  command -v podman > /dev/null || fail "podman not found: scripts/bootstrap.sh containers installs it"
  trap cleanup_on_failure EXIT
  for s in "${steps[@]}"; do "step_$s"; done
  log "done: ${steps[*]}"
}

main "$@"
