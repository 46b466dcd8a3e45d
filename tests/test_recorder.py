"""Flight recorder rotation: one log per engagement, the newest `keep` kept."""

from __future__ import annotations

import os
import time

from touchdownd.daemon.recorder import Recorder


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


def _fake_log(directory, name: str, mtime: float):
    p = directory / name
    p.write_text('{"type":"meta"}\n')
    os.utime(p, (mtime, mtime))
    return p


def test_a_clock_stepped_back_neither_deletes_the_new_log_nor_the_wrong_old_ones(tmp_path):
    # logs written while the clock ran in 2031 (a Pi without RTC, then NTP stepped it back)
    d = tmp_path / "flights"
    d.mkdir()
    future = time.time() + 5 * 365 * 86400
    old = [_fake_log(d, f"flight-{seq:06d}-20311231-2359{seq:02d}.jsonl", future + seq) for seq in range(1, 6)]
    rec = Recorder(d, keep=3)
    log = rec.open({"kind": "test"})
    log.close()
    assert log.path.exists(), "the log just opened was deleted"
    assert log.path.name.startswith("flight-000006-")  # after the highest sequence on disk, whatever the clock says
    assert rec.logs() == [old[3], old[4], log.path]
    assert not any(p.exists() for p in old[:3])


def test_the_sequence_survives_restarts_and_sorts_numerically(tmp_path):
    d = tmp_path / "flights"
    names = []
    for _ in range(3):  # three daemon runs, one engagement each
        log = Recorder(d, keep=10).open({})
        log.close()
        names.append(log.path.name)
    assert [n.split("-")[1] for n in names] == ["000001", "000002", "000003"]
    big = _fake_log(d, "flight-1000000-20260101-000000.jsonl", 0.0)  # past the zero padding
    log = Recorder(d, keep=2).open({})
    log.close()
    assert log.path.name.startswith("flight-1000001-") and Recorder(d, keep=2).logs() == [big, log.path]


def test_logs_of_the_old_naming_are_the_oldest_and_other_files_are_left_alone(tmp_path):
    d = tmp_path / "flights"
    d.mkdir()
    legacy = [_fake_log(d, f"flight-20990101-00000{i}-{i}.jsonl", time.time() + 1000 + i) for i in range(1, 4)]
    other = _fake_log(d, "flight-notes.jsonl", 0.0)
    rec = Recorder(d, keep=2)
    log = rec.open({})
    log.close()
    assert log.path.name.startswith("flight-000001-")
    assert rec.logs() == [legacy[2], log.path] and other.exists()
