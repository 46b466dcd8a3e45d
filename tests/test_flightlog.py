"""The flight log round-trips the pipeline's records."""

import json

from touchdownd.flightlog import FlightLog, command_from_json, observation_from_json, read_log, to_json
from touchdownd.records import Command, GimbalControl, GimbalSetpoint, Mode, Observation, Telemetry


def test_command_and_observation_round_trip(tmp_path):
    cmd = Command(
        t=1.5,
        mode=Mode.APPROACH,
        forward_m_s=1.2,
        right_m_s=-0.3,
        yaw_rate_deg_s=2.0,
        pan=GimbalSetpoint(GimbalControl.RATE, 4.0),
        tilt=GimbalSetpoint(GimbalControl.ANGLE, -60.0),
        zoom=3.0,
        source="h20t-zoom",
    )
    tel = Telemetry(t=1.5, gimbal_pan_deg=1.0, gimbal_tilt_deg=-60.0, zoom=3.0, source="h20t-zoom", heading_deg=10.0)
    obs = Observation.nothing(1.5, tel, last_detection_t=0.2)
    log = FlightLog(tmp_path / "f.jsonl", meta={"scenario": "x"})
    log.write(cmd)
    log.write(obs)
    log.close()
    recs = list(read_log(tmp_path / "f.jsonl"))
    assert [r["type"] for r in recs] == ["meta", "command", "observation"]
    assert command_from_json(recs[1]) == cmd
    back = observation_from_json(recs[2])
    assert back.detection_t == 0.2 and not back.detected and back.age_s == obs.age_s
    assert json.loads(json.dumps(to_json(obs)))["pad_pan_deg"] is None  # NaN is written as null


def test_malformed_log_line_names_its_line(tmp_path):
    p = tmp_path / "bad.jsonl"
    p.write_text('{"type": "meta"}\nnot json\n')
    import pytest

    with pytest.raises(ValueError, match="bad.jsonl:2"):
        list(read_log(p))
