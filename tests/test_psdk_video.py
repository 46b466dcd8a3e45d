"""The bridge's video (touchdownd.psdk.video): the 24-byte header, capture times on the wrapped ms
clock, H.264 through PyAV both ways (a discontinuity waits for a key frame: no half-decoded picture
becomes a frame), and the emulator's stream decoded by the daemon's PSDK camera."""

from __future__ import annotations

import asyncio
import threading
import time

import numpy as np
import pytest

pytest.importorskip("av", reason="the psdk extra (PyAV) is not installed")

from touchdownd.psdk.emulator import EmulatedAircraft, Emulator  # noqa: E402
from touchdownd.psdk.video import (  # noqa: E402
    HEADER,
    H264Decoder,
    H264Encoder,
    PsdkCamera,
    UnitHeader,
    VideoError,
    age_s,
    write_mp4,
)


def pattern(k: int, w: int = 320, h: int = 240) -> np.ndarray:
    """A textured picture that moves 3 px per frame."""
    rng = np.random.default_rng(7)
    base = (rng.random((h, w + 400)) * 255).astype(np.uint8)
    return np.ascontiguousarray(base[:, 3 * k : 3 * k + w])


def test_the_header_round_trips_and_bad_ones_are_named():
    h = UnitHeader(1234, 2**40 + 5, 0xFFFFFFF0, True, False)
    b = h.pack()
    assert len(b) == HEADER.size == 24 and b[:4] == b"TDV1" and UnitHeader.unpack(b) == h
    with pytest.raises(VideoError, match="bad magic"):
        UnitHeader.unpack(b"XXXX" + b[4:])
    with pytest.raises(VideoError, match="access unit of 0 bytes"):
        UnitHeader.unpack(UnitHeader(1, 1, 0, False, False).pack()[:4] + b"\0\0\0\0" + b[8:])
    # the ms clock wraps at 2^32: a unit captured 20 ms before the wrap is 30 ms old 10 ms after it
    assert age_s(0xFFFFFFEC, (2**32 + 10) / 1000.0) == pytest.approx(0.030)


def test_h264_both_ways_and_a_discontinuity_waits_for_a_key_frame():
    enc = H264Encoder(320, 240, fps=10, gop=10)
    units = [u for k in range(30) for u in enc.encode(pattern(k))]
    assert len(units) == 30 and units[0][1] and units[10][1] and not units[5][1]
    dec = H264Decoder()
    out = [f for u, key in units for f in dec.decode(u, key, False)]
    assert len(out) == 30 and out[0].shape == (240, 320)
    err = float(np.abs(out[12].astype(int) - pattern(12).astype(int)).mean())
    assert err < 12.0, err  # lossy, but the same picture
    # units 3-6 lost: flagged at unit 7, nothing until the key frame at 10, then every one
    dec = H264Decoder()
    got = []
    for i, (u, key) in enumerate(units):
        if 3 <= i <= 6:
            continue
        got.append((i, len(dec.decode(u, key, i == 7))))
    assert [i for i, n in got if n] == [0, 1, 2, *range(10, 30)]


def test_the_emulator_streams_and_the_psdk_camera_decodes(tmp_path):
    async def main() -> None:
        k = {"n": 0}

        def frame(ac: EmulatedAircraft) -> np.ndarray:
            k["n"] += 1
            return pattern(k["n"])

        emu = Emulator(tmp_path / "c.sock", video_path=tmp_path / "v.sock", frame_source=frame, video_fps=20.0)
        await emu.start()
        cam = PsdkCamera(str(tmp_path / "v.sock"), "h20t-wide", latency_s=0.05)
        cam.start()
        try:
            end = time.monotonic() + 10.0
            while cam.status().frames < 10 and time.monotonic() < end:
                await asyncio.sleep(0.05)
        finally:
            cam.close()
            await emu.stop()
        st = cam.status()
        f = cam.latest()
        assert st.frames >= 10 and f is not None and f.image.shape == (240, 320) and f.source == "h20t-wide"
        assert (
            f.t <= f.arrival_t - 0.05 and f.arrival_t - f.t < 1.0
        )  # captured before it arrived, by the bridge's clock
        assert cam.gaps == 0 and emu.video_units >= 10

    asyncio.run(main())


def test_the_decode_bench_decodes_every_frame_and_refuses_bad_sizes():
    from touchdownd.psdk.bench import bench_h264

    out = bench_h264(160, 120, 10, 1.0, 0)
    assert out["frames"] == out["decoded"] == 10 and out["threads"] == 1 and out["bitrate_mbit_s"] > 0
    assert out["decode_ms"]["median"] > 0 and 0 < out["one_core_share_at_fps"]
    with pytest.raises(ValueError, match="even sizes"):
        bench_h264(161, 120, 10, 1.0, 0)


@pytest.mark.parametrize("piece", [1, 7, 1000, 65536])
def test_the_bridges_access_unit_splitter_cuts_libx264s_stream_into_decodable_pictures(piece):
    """libx264's Annex-B stream, byte for byte, through the C bridge's splitter (psdk/src/td_video.c,
    read in pieces of ``piece`` bytes as PSDK's live-view callback hands them over): one unit per
    picture, key frames flagged where the encoder made them, and every picture decodes."""
    import shutil
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    if shutil.which("make") is None:
        pytest.skip("no make: the C bridge cannot be built here")
    subprocess.run(["make", "-s", "-C", str(root / "psdk"), "build/au_split"], check=True)
    enc = H264Encoder(320, 240, fps=10, gop=10)
    units = [u for k in range(25) for u in enc.encode(pattern(k))]
    stream = b"".join(u for u, _ in units)
    out = subprocess.run(
        [str(root / "psdk" / "build" / "au_split"), str(piece)], input=stream, capture_output=True, check=True
    ).stdout
    got, at = [], 0
    while at < len(out):
        h = UnitHeader.unpack(out[at : at + HEADER.size])
        got.append((out[at + HEADER.size : at + HEADER.size + h.length], h.key))
        at += HEADER.size + h.length
    assert [k for _, k in got] == [k for _, k in units]
    assert [u for u, _ in got] == [u for u, _ in units]
    dec = H264Decoder()
    assert sum(len(dec.decode(u, k, False)) for u, k in got) == 25


def test_the_stub_bridge_serves_live_view_on_its_video_socket(tmp_path):
    """The C bridge's whole video path (main.c: splitter, queue, header, one client) fed libx264's
    stream as PSDK's live-view callback would be, read by the daemon's PSDK camera."""
    import shutil
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    if shutil.which("make") is None:
        pytest.skip("no make: the C bridge cannot be built here")
    subprocess.run(["make", "-s", "-C", str(root / "psdk"), "stub"], check=True)
    enc = H264Encoder(320, 240, fps=10, gop=10)
    clip = tmp_path / "clip.h264"
    clip.write_bytes(b"".join(u for k in range(20) for u, _ in enc.encode(pattern(k))))
    vs = tmp_path / "video.sock"
    proc = subprocess.Popen(
        [
            str(root / "psdk/build/touchdownd-psdk-stub"),
            "--socket",
            str(tmp_path / "c.sock"),
            "--video-socket",
            str(vs),
        ],
        stdin=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        assert proc.stderr is not None and b"listening on" in proc.stderr.readline()
        cam = PsdkCamera(str(vs), "h20t-wide")
        cam.start()
        try:
            end = time.monotonic() + 5.0
            while not cam.status().open and time.monotonic() < end:
                time.sleep(0.02)
            time.sleep(0.1)  # the bridge has accepted it
            assert proc.stdin is not None
            proc.stdin.write(f"video {clip}\n".encode())
            proc.stdin.flush()
            while cam.status().frames < 19 and time.monotonic() < end:
                time.sleep(0.02)
        finally:
            cam.close()
        # the last unit stays in the splitter until the next one begins: 19 of 20 pictures
        assert cam.status().frames == 19 and cam.gaps == 0 and cam.latest().image.shape == (240, 320)
    finally:
        proc.terminate()
        proc.wait(5)


def test_the_emulator_renders_a_snapshot_off_its_loop_stamped_at_the_pose(tmp_path):
    """The picture is made on the video thread from a copy of the aircraft taken at its capture
    time (the loop runs on meanwhile); a picture due while one is being made is skipped."""

    async def main() -> None:
        seen: list[tuple[int, float, bool]] = []
        gate = threading.Event()

        def frame(ac: EmulatedAircraft) -> np.ndarray:
            seen.append((int(time.monotonic() * 1000.0), ac.height_m, ac is emu.aircraft))
            gate.wait(5.0)  # the first picture takes as long as the test says
            return pattern(len(seen))

        emu = Emulator(tmp_path / "c.sock", video_path=tmp_path / "v.sock", frame_source=frame, video_fps=20.0)
        await emu.start()
        r, w = await asyncio.open_unix_connection(str(tmp_path / "v.sock"))
        try:
            end = time.monotonic() + 10.0
            while not seen and time.monotonic() < end:
                await asyncio.sleep(0.01)
            emu.aircraft.height_m = 7.0  # while the first picture is being made
            while emu.video_skipped < 2 and time.monotonic() < end:
                await asyncio.sleep(0.01)
            gate.set()
            h = UnitHeader.unpack(await asyncio.wait_for(r.readexactly(HEADER.size), 5.0))
            await r.readexactly(h.length)
        finally:
            gate.set()
            w.close()
            await emu.stop()
        t_render, height, live = seen[0]
        assert not live and height == 20.0  # a snapshot: the change during the render is not in it
        assert h.capture_ms <= t_render and h.key  # stamped when the snapshot was taken
        assert emu.video_skipped >= 2 and emu.aircraft.height_m == 7.0

    asyncio.run(main())


def test_write_mp4_puts_each_picture_at_its_capture_time(tmp_path):
    import av

    enc = H264Encoder(320, 240, fps=10)
    raw = tmp_path / "c.h264"
    times = []
    with open(raw, "wb") as f:
        for k in range(12):
            for unit, _ in enc.encode(pattern(k)):
                f.write(unit)
                times.append(1000 + 250 * k)  # 4 pictures a second
    assert write_mp4(raw, times, tmp_path / "c.mp4") == 12
    with av.open(str(tmp_path / "c.mp4")) as c:
        frames = list(c.decode(video=0))
    assert len(frames) == 12 and frames[-1].time == pytest.approx(11 * 0.25)
