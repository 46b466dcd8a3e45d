"""``touchdownd bench pipeline`` runs end to end and reports what it measured (no timing asserted)."""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_pipeline_prints_and_writes_its_summary(tmp_path):
    out = tmp_path / "pipeline.json"
    r = subprocess.run(
        [sys.executable, "-m", "touchdownd.cli", "bench", "pipeline", "--duration", "3", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    s = json.loads(out.read_text())
    assert s == json.loads(r.stdout)
    assert s["stream"].startswith("1920x1440") and s["camera"] == "h20t-wide"
    assert set(s["detector_hz"]) == set(s["recall"]) == {"full_frame", "tracking"}
    assert s["recall"]["full_frame"] > 0.9 and s["recall"]["tracking"] > 0.9  # the pad is in every frame
    assert s["fps_in"] > 0 and s["fps_out"] > 0 and s["detected"] > 0.5  # the pad is in every frame
    assert set(s["latency_ms"]) == {"p50", "p99", "max", "mean"} and s["latency_ms"]["p50"] > 0
    rss = s["rss_mb"]
    assert rss["worker"] > 0 and abs(rss["total"] - (rss["daemon"] + rss["worker"])) <= 0.2
    cpu = s["cpu_share"]
    assert set(cpu) == {"daemon", "worker"} and cpu["worker"] > 0.05 and cpu["daemon"] > 0  # the detector works


def test_bench_pipeline_of_the_unmarked_set_fuses_a_map_and_reports_each_process(tmp_path):
    """``--classifier``: classifier and geometric workers on the stream and a level pair, both fused
    into a ground map: depth frames were fused, the level ground offers discs, every process's CPU
    share and memory are there (no timing asserted)."""
    out = tmp_path / "unmarked.json"
    r = subprocess.run(
        [sys.executable, "-m", "touchdownd.cli", "bench", "pipeline", "--classifier", "--duration", "4",
         "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    s = json.loads(out.read_text())
    assert s["fps_out"] > 0 and s["depth_frames_fused"] >= 1 and s["level_discs_last"] >= 1
    assert set(s["cpu_share"]) == {"daemon", "classifier_worker", "geometric_worker", "marker_worker_idle"}
    assert s["cpu_share"]["classifier_worker"] > 0.05 and s["cpu_share"]["geometric_worker"] > 0.05
    rss = s["rss_mb"]
    parts = ("daemon", "classifier_worker", "geometric_worker", "marker_worker_idle")
    assert all(rss[k] > 0 for k in parts) and abs(rss["total"] - sum(rss[k] for k in parts)) <= 0.3
