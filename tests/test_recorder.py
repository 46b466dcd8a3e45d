"""Flight recorder rotation: one log per engagement, the newest `keep` kept."""

from __future__ import annotations

import os
import time

from touchdownd.recorder import Recorder


def test_recorder_keeps_the_newest_logs(tmp_path):
    rec = Recorder(tmp_path / "flights", keep=3)
    paths = []
    for i in range(5):
        log = rec.open({"kind": "test", "i": i})
        log.write_raw({"type": "end", "t": float(i)})
        log.close()
        paths.append(log.path)
        t = time.time() - 100 + i  # distinct, increasing modification times
        os.utime(log.path, (t, t))
    rec.rotate()
    left = rec.logs()
    assert left == paths[2:] and all(p.stat().st_size > 0 for p in left)
