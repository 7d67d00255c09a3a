# The two commands the README opens with. Both set up ./.venv themselves.
HTTP_PORT ?= 8000
GRPC_PORT ?= 50051
HOST ?= 0.0.0.0

.PHONY: serve test lint proto bench containers

serve:
	scripts/bootstrap.sh
	.venv/bin/graspd serve --host $(HOST) --http-port $(HTTP_PORT) --grpc-port $(GRPC_PORT)

test:
	scripts/bootstrap.sh dev,sim,train
	$(MAKE) --no-print-directory lint
	.venv/bin/python -m pytest -q

# Lint, format check and type check (configured in pyproject.toml); part of `make test`.
lint:
	scripts/bootstrap.sh dev,sim,train
	.venv/bin/ruff check .
	.venv/bin/ruff format --check .
	.venv/bin/mypy

# Regenerate the protobuf/gRPC modules from proto/ (committed; a test checks they match).
proto:
	scripts/bootstrap.sh dev
	.venv/bin/python -m service.proto.generate

bench:
	scripts/bootstrap.sh dev
	.venv/bin/graspd bench latency

# The images and the compose topology for real with podman (scripts/containers.sh: build, run read-only,
# compose with 2 replicas + nginx + Prometheus + the sim client, podman kube play, a replica killed
# under load); tests/test_containers.py, which the default test run leaves out.
containers:
	scripts/bootstrap.sh dev,sim,train
	scripts/bootstrap.sh containers
	.venv/bin/python -m pytest -q -m containers tests/test_containers.py
