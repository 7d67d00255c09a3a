#!/usr/bin/env python3
"""Fuzz a live graspd at scale: schemathesis over the whole REST API, mutated protobuf into gRPC Plan.

    .venv/bin/python scripts/fuzz.py [--rest-cases 10000] [--grpc-cases 10000] [--out bench-out/fuzz]
    .venv/bin/python scripts/fuzz.py --http http://127.0.0.1:8000 --grpc 127.0.0.1:50051   # a running server

A command, not a test: tests/test_fuzz.py is the bounded version in the suite. Without --http /
--grpc it starts ``graspd serve`` on loopback (client.local_server). REST: every operation of
/openapi.json, schema-valid (positive) and schema-violating (negative) cases from schemathesis,
each checked with schemathesis' not_a_server_error; the small operations get what hypothesis
finds for them, /v1/plan the rest of --rest-cases. gRPC: random bytes, truncations and bit flips
of a valid PlanRequest, and protobuf-looking junk in field 1 (as the suite's test), --grpc-cases
of them. Reports the answers by status / code, every 5xx / INTERNAL / UNKNOWN, whether the server
still plans and is alive, and its RSS before and after (started server only). Writes fuzz.json;
exit status 1 when anything was found.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import grpc
import httpx
import numpy as np
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis.errors import Unsatisfiable
from schemathesis.checks import not_a_server_error
from schemathesis.core.result import Err, Ok
from schemathesis.generation import GenerationMode

REPO = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(REPO), str(REPO / "tests")]

from loopback import plan_request_mutations, table_scene  # noqa: E402  (the suite's scene and mutations)

from client.bench.load import rss_mib  # noqa: E402  (the repository, not an installed copy)
from client.graspd_client import GrpcClient  # noqa: E402
from client.local_server import LocalServer  # noqa: E402

BAD_GRPC = frozenset({"INTERNAL", "UNKNOWN", "DATA_LOSS", "UNAVAILABLE"})
FINDINGS_KEPT = 20


def fuzz_rest(http_url: str, total: int, log) -> dict[str, Any]:
    schema = schemathesis.openapi.from_url(f"{http_url}/openapi.json")
    results = list(schema.get_all_operations())
    invalid = [str(r.err()) for r in results if isinstance(r, Err)]
    operations = [r.ok() for r in results if isinstance(r, Ok)]
    statuses: Counter[str] = Counter()
    findings: list[dict[str, Any]] = []
    per_operation: dict[str, int] = {}
    plan_ops = [op for op in operations if op.path == "/v1/plan"]
    small = [op for op in operations if op.path != "/v1/plan"]
    # What hypothesis finds for the small operations (a GET without parameters has one case), the
    # rest of the budget to /v1/plan, half schema-valid and half schema-violating.
    budget: list[tuple[Any, GenerationMode, int]] = [
        (op, mode, 200) for op in small for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE)
    ]
    for operation, mode, max_examples in budget:
        per_operation[f"{operation.method.upper()} {operation.path} {mode.value}"] = _run(
            operation, mode, max_examples, statuses, findings
        )
    done = sum(per_operation.values())
    left = max(total - done, 0)
    for i, mode in enumerate((GenerationMode.POSITIVE, GenerationMode.NEGATIVE)):
        for operation in plan_ops:
            share = left // 2 + (left % 2 if i == 0 else 0)
            key = f"{operation.method.upper()} {operation.path} {mode.value}"
            # hypothesis stops at max_examples valid cases; ask until this share is reached
            count = 0
            seed = 0
            while count < share:
                found = _run(operation, mode, share - count, statuses, findings, seed=seed)
                if found == 0:
                    break
                count += found
                seed += 1
                log(f"rest: {key}: {count} / {share}")
            per_operation[key] = count
    return {
        "cases": sum(per_operation.values()),
        "per_operation": per_operation,
        "statuses": dict(sorted(statuses.items())),
        "server_errors": sum(n for status, n in statuses.items() if status.startswith("5")),
        "findings": findings[:FINDINGS_KEPT],
        "findings_total": len(findings),
        "invalid_operations": invalid,
    }


def _run(operation, mode, max_examples: int, statuses: Counter, findings: list, seed: int = 0) -> int:
    count = 0

    # a new seed per round gives new cases where hypothesis stopped early
    @hypothesis_seed(seed)
    @given(case=operation.as_strategy(generation_mode=mode))
    @settings(
        max_examples=max_examples,
        deadline=None,
        suppress_health_check=list(HealthCheck),
        database=None,
        derandomize=False,
    )
    def fuzz(case) -> None:
        nonlocal count
        count += 1
        try:
            response = case.call(timeout=30)
        except Exception as exc:  # a connection dropped or reset: the server's fault too
            statuses["exception"] += 1
            findings.append({"operation": operation.path, "error": repr(exc)[:300]})
            return
        statuses[str(response.status_code)] += 1
        try:
            case.validate_response(response, checks=[not_a_server_error])
        except Exception as exc:  # schemathesis raises its own failure types
            findings.append({"operation": operation.path, "status": response.status_code, "error": str(exc)[:500]})

    with contextlib.suppress(Unsatisfiable):  # e.g. no schema-violating case for a GET without parameters
        fuzz()
    return count


def fuzz_grpc(target: str, cases: int, seed: int, log) -> dict[str, Any]:
    codes: Counter[str] = Counter()
    findings: list[dict[str, Any]] = []
    with GrpcClient(target) as client:
        valid = client.request(table_scene()[:2000], {"seed": 1}).SerializeToString()
        raw_plan = client.channel.unary_unary(
            "/graspd.v1.GraspPlanner/Plan", request_serializer=None, response_deserializer=None
        )
        for i, data in enumerate(plan_request_mutations(np.random.default_rng(seed), valid, cases)):
            try:
                raw_plan(data, timeout=30)
                code = "OK"
            except grpc.RpcError as exc:
                code = exc.code().name
                detail = exc.details() or ""
                if code in BAD_GRPC or "Traceback" in detail:
                    findings.append({"case": i, "code": code, "detail": detail[:300], "data": data[:64].hex()})
            codes[code] += 1
            if (i + 1) % 2000 == 0:
                log(f"grpc: {i + 1} / {cases}: {dict(codes)}")
    return {
        "cases": sum(codes.values()),
        "codes": dict(sorted(codes.items())),
        "bad": sum(n for code, n in codes.items() if code in BAD_GRPC),
        "findings": findings[:FINDINGS_KEPT],
        "findings_total": len(findings),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rest-cases", type=int, default=10_000, help="REST cases in all (at least)")
    parser.add_argument("--grpc-cases", type=int, default=10_000, help="gRPC Plan messages")
    parser.add_argument("--http", help="a running server's REST base URL (default: start one on loopback)")
    parser.add_argument("--grpc", help="a running server's gRPC host:port")
    parser.add_argument("--seed", type=int, default=0, help="the gRPC mutations' seed")
    parser.add_argument("--out", type=Path, default=Path("bench-out/fuzz"), help="folder for fuzz.json")
    args = parser.parse_args(argv)
    if (args.http is None) != (args.grpc is None):
        parser.error("--http and --grpc go together (or neither: a server is started)")
    if args.rest_cases < 0 or args.grpc_cases < 0:
        parser.error("--rest-cases and --grpc-cases must be >= 0")

    def log(message: str) -> None:
        print(f"[fuzz {time.strftime('%H:%M:%S')}] {message}", flush=True)

    report: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="graspd-fuzz-") as tmp:
        server = None
        if args.http is None:
            server = LocalServer(Path(tmp) / "serve.log", extra_args=["--log-level", "error"]).start()
            http_url, grpc_target = server.http_url, server.grpc_target
        else:
            http_url, grpc_target = args.http, args.grpc
        try:
            pid = server.process.pid if server is not None and server.process is not None else None
            if pid is not None:
                report["rss_before_mib"] = round(rss_mib(pid), 1)
            start = time.monotonic()
            report["rest"] = fuzz_rest(http_url, args.rest_cases, log)
            report["rest"]["seconds"] = round(time.monotonic() - start, 1)
            log(f"rest: {report['rest']['cases']} cases, statuses {report['rest']['statuses']}")
            start = time.monotonic()
            report["grpc"] = fuzz_grpc(grpc_target, args.grpc_cases, args.seed, log)
            report["grpc"]["seconds"] = round(time.monotonic() - start, 1)
            log(f"grpc: {report['grpc']['cases']} cases, codes {report['grpc']['codes']}")
            with GrpcClient(grpc_target) as client:
                report["plans_after"] = len(client.plan(table_scene())["grasps"])
            report["ready_after"] = httpx.get(f"{http_url}/readyz", timeout=10).status_code
            if pid is not None:
                report["rss_after_mib"] = round(rss_mib(pid), 1)
                report["server_alive"] = server is not None and server.process.poll() is None  # type: ignore[union-attr]
        finally:
            if server is not None:
                server.stop()
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "fuzz.json").write_text(json.dumps(report, indent=2))
    found = report["rest"]["findings_total"] + report["grpc"]["findings_total"]
    summary = {k: v for k, v in report.items() if k not in ("rest", "grpc")}
    log(
        f"REST {report['rest']['cases']} cases ({report['rest']['server_errors']} 5xx), gRPC {report['grpc']['cases']} "
        f"({report['grpc']['bad']} INTERNAL/UNKNOWN/DATA_LOSS/UNAVAILABLE), {found} findings; {summary}"
    )
    healthy = report["plans_after"] > 0 and report["ready_after"] == 200 and report.get("server_alive") is not False
    return 1 if found or not healthy else 0


if __name__ == "__main__":
    sys.exit(main())
