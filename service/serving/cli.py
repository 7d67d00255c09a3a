"""``graspd serve``: REST and gRPC from one process, until SIGTERM / SIGINT.

Settings come from flags over ``GRASPD_*`` env vars (see ``service.serving.settings``);
nothing is configured at import time.
"""

from __future__ import annotations

import argparse
import logging
import signal
import ssl
import sys
import threading
from pathlib import Path
from types import FrameType
from typing import Any

import uvicorn

from service.pipeline.jaw_check import jaw_check_threads, set_jaw_check_threads
from service.runtime.blas_threads import blas_threads, limit_blas_threads
from service.runtime.model_slots import load_models
from service.runtime.onnx_model import ModelLoadError
from service.serving import logs
from service.serving.compile_cache import seed_compile_cache
from service.serving.dataplane import Planner
from service.serving.grpc.server import create_grpc_server
from service.serving.metrics import Metrics
from service.serving.rest.app import create_app
from service.serving.settings import add_arguments, settings_from

# How long before uvicorn's graceful timeout a REST plan still running gives up and answers
# 503 "shutting down" (the answer has to be written before uvicorn cancels the request).
REST_SHUTDOWN_MARGIN_S = 0.5


def serve(args: argparse.Namespace) -> int:
    """REST + gRPC until SIGTERM / SIGINT, then a graceful stop.

    First signal: readiness off at once (``/readyz`` 503, gRPC health
    NOT_SERVING), both listeners keep serving for ``drain_delay_s``, then stop
    accepting; in-flight plans get ``shutdown_grace_s`` to finish; exit 0.
    A second signal skips the waits.
    """
    try:
        settings = settings_from(args)
    except ValueError as exc:
        print(f"graspd serve: {exc}", file=sys.stderr)
        return 2
    logs.configure(settings.log_level, settings.log_format)
    log = logging.getLogger("graspd")
    try:  # before any listener opens: a replica never serves without its models
        models = load_models(settings.model_selection, Path(settings.models_dir), threads=settings.model_threads)
    except ModelLoadError as exc:
        log.error("cannot start: %s", exc)
        print(f"graspd serve: cannot start: {exc}", file=sys.stderr)
        return 3
    log.info("models loaded", extra={"models": models.versions()})
    limit_blas_threads(settings.blas_threads)  # numpy's and scipy's OpenBLAS are both loaded by now
    log.info("BLAS threads", extra={"blas_threads": blas_threads()})
    set_jaw_check_threads(settings.jaw_check_threads)
    log.info("jaw-check threads", extra={"jaw_check_threads": jaw_check_threads()})
    seed_compile_cache()  # before the warm-up plan compiles anything
    planner = Planner.from_settings(settings, Metrics(), models)
    grpc_server = create_grpc_server(settings, planner)
    app = create_app(settings, planner)
    grpc_server.start()
    log.info(
        "gRPC listening on %s:%d",
        settings.host,
        grpc_server.port,
        extra={"tls": settings.tls, "mtls": settings.tls_client_ca_file is not None},
    )
    planner.start_warm_up()
    ssl_options: dict[str, Any] = {}
    if settings.tls:
        ssl_options = {"ssl_certfile": settings.tls_cert_file, "ssl_keyfile": settings.tls_key_file}
        if settings.tls_client_ca_file:
            ssl_options.update(ssl_ca_certs=settings.tls_client_ca_file, ssl_cert_reqs=ssl.CERT_REQUIRED)
    graceful_s = max(int(round(settings.shutdown_grace_s)), 1)  # uvicorn's graceful timeout is whole seconds
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.http_port,
        log_level=settings.log_level,
        access_log=False,
        log_config=None,
        timeout_graceful_shutdown=graceful_s,
        **ssl_options,
    )
    grpc_stopped = threading.Event()
    grpc_stopped.set()  # nothing to wait for until the stop starts

    def stop_listeners() -> None:
        """Stop accepting on both: gRPC refuses new RPCs and gives running ones the grace period."""
        grpc_stopped.clear()
        done = grpc_server.stop(settings.shutdown_grace_s)

        def wait_for_running_rpcs() -> None:
            done.wait(settings.shutdown_grace_s + 1)
            grpc_stopped.set()

        threading.Thread(target=wait_for_running_rpcs, daemon=True).start()

    class GracefulServer(uvicorn.Server):
        draining = False

        def handle_exit(self, sig: int, frame: FrameType | None) -> None:
            if self.draining:  # second signal: no more waiting
                self.force_exit = True
                super().handle_exit(sig, frame)
                return
            self.draining = True
            log.info(
                "signal %d: draining",
                sig,
                extra={"in_flight": planner.in_flight, "drain_delay_s": settings.drain_delay_s},
            )
            planner.start_draining()

            def close() -> None:
                # REST plans still running answer 503 "shutting down" a little before uvicorn's
                # graceful timeout would cut them off with a bare 500.
                planner.stopping(graceful_s - REST_SHUTDOWN_MARGIN_S)
                grpc_server.enter_graceful_shutdown()
                stop_listeners()
                uvicorn.Server.handle_exit(self, sig, frame)

            if settings.drain_delay_s > 0:
                threading.Timer(settings.drain_delay_s, close).start()
            else:
                close()

    server = GracefulServer(config)
    try:
        server.run()  # returns after the graceful stop, then re-raises the signal
    except KeyboardInterrupt:
        pass
    finally:
        if not server.draining:  # uvicorn stopped by itself (e.g. a bind error)
            stop_listeners()
        grpc_stopped.wait(settings.shutdown_grace_s + 2)
        finished = planner.wait_idle(settings.shutdown_grace_s)
        log.info("stopped", extra={"in_flight_left": planner.in_flight, "clean": finished})
    return 0 if server.started or server.draining else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="graspd serve", description="Serve REST and gRPC until SIGINT / SIGTERM.")
    add_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    """``graspd serve [flags]``: ``argv`` is what follows ``serve``."""
    args = build_parser().parse_args(sys.argv[1:] if argv is None else list(argv))
    # SIGTERM stops like Ctrl-C (KeyboardInterrupt), also before uvicorn installs its handlers.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    return serve(args)


if __name__ == "__main__":
    sys.exit(main())
