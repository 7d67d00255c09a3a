"""``graspd bench load``: the load loops and summaries in process, and one tiny end-to-end run."""

from __future__ import annotations

import json
import time

import pytest

from client.balancer import render, server_lines
from client.bench.cli import main
from client.bench.load import Sample, closed_loop, open_loop, summarize


def _fake(latency_s: float = 0.01, code: str = "OK"):
    def call() -> Sample:
        start = time.monotonic()
        time.sleep(latency_s)
        return Sample(start, time.monotonic() - start, code, 1)

    return call


def test_closed_loop_keeps_the_concurrency_and_stops_on_time() -> None:
    start = time.monotonic()
    samples = closed_loop(_fake(0.02), concurrency=3, duration_s=0.3)
    assert time.monotonic() - start < 0.6
    assert 20 <= len(samples) <= 60  # ~3 x 0.3 / 0.02 = 45


def test_open_loop_issues_at_the_rate_whatever_the_answers() -> None:
    samples = open_loop(_fake(0.2), rate_rps=50, duration_s=0.4)
    assert len(samples) == 20  # not limited by the 0.2 s answers


def test_summary_counts_errors_by_code() -> None:
    samples = [Sample(0, 0.1 * i, "OK", 1) for i in range(1, 11)] + [
        Sample(0, 0.01, "RESOURCE_EXHAUSTED", 1),
        Sample(0, 0.5, "UNAVAILABLE", 2, ("UNAVAILABLE",)),
    ]
    summary = summarize(samples, duration_s=2.0)
    assert summary["ok"] == 10 and summary["errors"] == 2 and summary["ok_per_s"] == 5.0
    assert summary["errors_by_code"] == {"RESOURCE_EXHAUSTED": 1, "UNAVAILABLE": 1}
    assert (
        summary["p50_ms"] == pytest.approx(550.0)
        and summary["retried"] == 1
        and summary["retried_after"] == {"UNAVAILABLE": 1}
    )


def test_template_rendering_is_envsubst_like() -> None:
    assert render("a ${X} $host ${Y}", {"X": "1", "Y": "2"}) == "a 1 $host 2"
    with pytest.raises(KeyError, match="Z"):
        render("${Z}", {})
    assert server_lines(["h:1", "h:2"]).count("server ") == 2


def test_bench_load_end_to_end_tiny(tmp_path) -> None:
    assert (
        main(
            [
                "load",
                "--duration-s",
                "1.5",
                "--memory-minutes",
                "0",
                "--max-in-flight",
                "1",
                "--out",
                str(tmp_path),
                "--quiet",
            ]
        )
        == 0
    )
    report = json.loads((tmp_path / "load.json").read_text())
    assert report["sustained"]["1"]["ok"] > 0 and report["sustained"]["2"]["ok"] > 0
    assert report["ratio_2_to_1"] > 0
    assert report["fault"]["client_visible_failures"] == 0  # one replica killed, client retries on
    assert report["overload"]["health_probes"]["non_200"] == 0
    assert "2 : 1 replicas throughput ratio" in (tmp_path / "load.md").read_text()
