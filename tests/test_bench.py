"""The latency benchmark's code path, on tiny sizes, against the suite's real server."""

from __future__ import annotations

import json

import pytest

from client.bench.cli import main
from client.bench.latency import TRANSPORTS


def test_latency_bench_writes_tables(server, tmp_path) -> None:
    out = tmp_path / "latency"
    code = main(
        [
            "latency",
            "--repeats",
            "1",
            "--sizes",
            "2000,6000",
            "--out",
            str(out),
            "--quiet",
            "--profile",
            "1",
            "--http",
            server.http_url,
            "--grpc",
            server.grpc_target,
        ]
    )
    assert code == 0
    report = json.loads((out / "latency.json").read_text())
    assert {"filter", "plane", "segment", "sample", "score", "total"} <= set(report["stages"])
    # each stage's CPU time beside its wall time, for every scorer the server has the model for
    assert {"analytic", "combined", "success"} == set(report["stages_by_scorer"])
    for stages in report["stages_by_scorer"].values():
        assert stages["score (CPU)"]["median_ms"] > 0 and "total (CPU)" in stages
    assert "score.success" in report["stages_by_scorer"]["success"]
    assert report["standard_points"] > 250_000  # the 640x480 view
    for size in ("2000", "6000"):
        assert set(report["round_trips"][size]) == set(TRANSPORTS)
        assert all(cell["median_ms"] > 0 for cell in report["round_trips"][size].values())
    markdown = (out / "latency.md").read_text()
    assert "| 6,000 |" in markdown
    # the profile: the plan's own functions, heaviest own time first
    profile = report["profile"]
    assert report["profile_scorer"] == "analytic" and len(profile) > 5
    assert [row["own_ms"] for row in profile] == sorted((row["own_ms"] for row in profile), reverse=True)
    assert any("service/pipeline/" in row["function"] for row in profile)
    assert "## Profile, scorer=analytic" in markdown


def test_latency_bench_times_plan_options_beside_the_defaults(server, tmp_path, capsys) -> None:
    out = tmp_path / "latency"
    options = {"sampling": {"seeds_per_object": 8}}
    common = ["latency", "--repeats", "1", "--sizes", "2000", "--scorers", "analytic", "--quiet", "--out", str(out)]
    servers = ["--http", server.http_url, "--grpc", server.grpc_target]
    assert main([*common, *servers, "--plan-options", json.dumps(options)]) == 0
    report = json.loads((out / "latency.json").read_text())
    assert set(report["stages_by_scorer"]) == {"analytic", "analytic, options"}
    assert report["plan_options"] == options
    assert "seeds_per_object" in (out / "latency.md").read_text()
    # an option the wire does not have is the command line's error, named
    with pytest.raises(SystemExit) as exited:
        main([*common, *servers, "--plan-options", json.dumps({"sampling": {"seeds": 8}})])
    assert exited.value.code == 2
    assert "--plan-options" in capsys.readouterr().err


def test_latency_bench_times_plans_with_helpers_beside_plans_without(server, tmp_path) -> None:
    out = tmp_path / "latency"
    common = ["latency", "--repeats", "1", "--sizes", "2000", "--scorers", "analytic", "--quiet", "--out", str(out)]
    servers = ["--http", server.http_url, "--grpc", server.grpc_target]
    assert main([*common, *servers, "--plan-processes", "0,1"]) == 0
    report = json.loads((out / "latency.json").read_text())
    assert set(report["stages_by_scorer"]) == {"analytic", "analytic, 1 helper"}
    for stages in report["stages_by_scorer"].values():
        assert stages["total (process CPU)"]["median_ms"] > 0
    assert len(report["blas_threads"]) >= 2 and set(report["blas_threads"].values()) == {1}  # as graspd serve
    with pytest.raises(SystemExit):
        main([*common, *servers, "--plan-processes", "-1"])
