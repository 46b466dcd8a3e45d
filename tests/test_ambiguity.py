"""The ambiguity metric (touchdownd.markers.ambiguity, Eq. 10-11) and its command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from touchdownd.cli import main
from touchdownd.markers.ambiguity import (
    PoseSample,
    quat_angle,
    quat_from_matrix,
    read_series,
    summary,
)


def q_about_x(rad: float) -> tuple[float, float, float, float]:
    return (math.cos(rad / 2), math.sin(rad / 2), 0.0, 0.0)


def series(flips: set[int], n: int = 100, dt: float = 1 / 30) -> list[PoseSample]:
    """The camera 1 m up and 0.5 m off the marker's x axis, drifting; at each frame in ``flips``
    the solution flips (x changes sign, the orientation turns by 40 deg) and flips back next."""
    out = []
    flipped = False
    for i in range(n):
        flipped = i in flips
        x = 0.5 + 0.001 * i
        out.append(PoseSample(i * dt, (-x if flipped else x, 0.2, 1.0), q_about_x(math.radians(40 if flipped else 0))))
    return out


def test_a_flip_and_its_return_are_two_discontinuities_and_slow_motion_none():
    s = summary(series({30, 70}))
    assert s["frames"] == 100 and s["discontinuities"] == 4 and s["r"] == pytest.approx(0.04)
    assert s["at_s"] == pytest.approx([30 / 30, 31 / 30, 70 / 30, 71 / 30], abs=1e-3)
    assert summary(series(set()))["discontinuities"] == 0
    # a sign change near zero with no angular spike is noise, not a flip (Eq. 11's purpose)
    calm = [PoseSample(i / 30, (0.001 * (-1) ** i, 0.2, 1.0), q_about_x(0.001 * i)) for i in range(50)]
    assert summary(calm)["discontinuities"] == 0
    # an angular spike without a flip is not one either
    spin = [PoseSample(i / 30, (0.5, 0.2, 1.0), q_about_x(0.5 * i)) for i in range(50)]
    assert summary(spin)["discontinuities"] == 0


def test_quaternions_from_matrices_and_their_distance():
    for axis in np.eye(3):
        for ang in (0.1, 1.0, 3.0):
            K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
            R = np.eye(3) + math.sin(ang) * K + (1 - math.cos(ang)) * K @ K
            assert quat_angle(quat_from_matrix(R), (1.0, 0.0, 0.0, 0.0)) == pytest.approx(ang, abs=1e-9)


def test_the_command_reads_csv_and_json_lines_and_names_bad_input(tmp_path, capsys):
    rows = series({10})
    csv_path = tmp_path / "poses.csv"
    csv_path.write_text(
        "t,x,y,z,qw,qx,qy,qz,extra\n"
        + "".join(f"{s.t},{s.p[0]},{s.p[1]},{s.p[2]},{s.q[0]},{s.q[1]},{s.q[2]},{s.q[3]},1\n" for s in rows)
        + "9.0,,,,,,,,1\n"  # a frame without a pose
    )
    assert main(["markers", "ambiguity", str(csv_path), "--json", str(tmp_path / "r.json")]) == 0
    out = json.loads((tmp_path / "r.json").read_text())
    assert out["frames"] == 100 and out["discontinuities"] == 2
    jl = tmp_path / "poses.jsonl"
    jl.write_text(
        "".join(json.dumps({"t": s.t, "position": list(s.p), "quaternion": list(s.q)}) + "\n" for s in rows)
        + json.dumps({"t": 9.0, "pose": None})
        + "\n"
    )
    assert [s.p for s in read_series(jl)] == [s.p for s in rows]
    capsys.readouterr()
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y\n0,1,2\n")
    assert main(["markers", "ambiguity", str(bad)]) == 2
    assert "lacks z, qw, qx, qy, qz" in capsys.readouterr().err
    bad.write_text('{"t": 0, "x": 1, "y": 2, "z": "far", "qw": 1, "qx": 0, "qy": 0, "qz": 0}\n')
    assert main(["markers", "ambiguity", str(bad)]) == 2
    assert "bad.csv:1 z: 'far' is not a number" in capsys.readouterr().err


def test_the_whycode_command_writes_markers_that_read_back(tmp_path, capsys):
    import cv2

    from touchdownd.perception.whycode import WhyCodeDetector

    assert main(["markers", "whycode", "--bits", "7", "--ids", "3,18", "--png-px", "256", "--out", str(tmp_path)]) == 0
    for i in (3, 18):
        img = cv2.imread(str(tmp_path / f"whycode-7bit-id{i:02d}.png"), cv2.IMREAD_GRAYSCALE)
        assert [m.marker_id for m in WhyCodeDetector(bits=7).detect(img)] == [i]
        assert (tmp_path / f"whycode-7bit-id{i:02d}.svg").read_text().startswith("<svg")
    assert main(["markers", "whycode", "--bits", "6", "--ids", "10", "--out", str(tmp_path)]) == 2
    assert "IDs 1..9" in capsys.readouterr().err


def test_a_pad_not_in_the_config_is_named_by_the_bench_and_the_demo(capsys):
    assert main(["bench", "landing", "--scenario", "close", "--runs", "1", "--pad", "nope"]) == 2
    assert "--pad 'nope': not in pads.yaml" in capsys.readouterr().err
    assert main(["demo", "--pad", "nope"]) == 2
    assert "--pad 'nope': not in pads.yaml" in capsys.readouterr().err


def test_flips_by_off_nadir_on_the_pose_baselines_reference_log(capsys):
    """close seed 0 with --policy pose: the pose put the pad behind the vehicle only near the
    nadir, never beyond 10 deg; a log of the angle-only landing is refused by name."""
    from touchdownd.markers.ambiguity import flips_by_off_nadir
    from touchdownd.sim import reference

    out = flips_by_off_nadir([reference.path_of("close-pose", 0)])
    first, *rest = out["bands"]
    assert first["from_deg"] == 0.0 and 0 < first["flipped"] < first["ticks"]
    assert rest and all(b["flipped"] == 0 for b in rest)
    assert out["ticks"] == sum(b["ticks"] for b in out["bands"]) and out["flipped"] == first["flipped"]
    demo = reference.path_of("demo", 1)
    assert main(["markers", "flips", str(demo)]) == 2
    assert f"{demo}: no pose-baseline ticks" in capsys.readouterr().err
