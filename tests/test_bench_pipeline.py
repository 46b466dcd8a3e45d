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
