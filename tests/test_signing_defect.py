"""The pymavlink signing defect touchdownd works around, reproduced (``touchdownd.vehicle.signing``).

The ``test_pymavlink_*`` tests document UPSTREAM behaviour: they assert that the installed
pymavlink HAS the defect. Its ``MAVLink.check_signature`` (generated from
``pymavlink/generator/mavgen_python.py`` into every dialect; 2.4.50:
``pymavlink/dialects/v20/ardupilotmega.py`` line 22786, before the comparison at 22788-22795)
stores a signed frame's timestamp as its stream's newest *before* it compares the signature. So
one frame anyone can make -- the "signed" flag, a valid CRC, a genuine stream's (link id, system
id, component id), six garbage bytes as signature and a timestamp near 2^48 -- is rejected, yet
from then on every genuine frame of that stream is "old" and rejected too.

If a ``test_pymavlink_*`` test fails, pymavlink has changed: its message says what no longer
happens. Re-read ``check_signature`` in the installed dialect; if it compares the signature
first, the workaround may be dropped (touchdownd never enables pymavlink's signing on a link it
reads; ``Signer.check`` checks signatures itself) -- or kept, it costs nothing.

The ``test_touchdownd_*`` tests give touchdownd's signing path the same frames: ``Signer.check``
and the link's two inbound paths (``SignedLink.screen``, pymavlink's parser as on a stream
link; ``_inbound_datagram``, cut by length fields as a UDP link that routes commands) keep
accepting the genuine stream after the forged frame.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import logging
import struct
import time
from types import SimpleNamespace
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.generator.mavcrc import x25crc

from touchdownd.vehicle.signed_link import Link, SignedLink
from touchdownd.vehicle.signing import BAD_SIGNATURE, MAX_TIMESTAMP, OK, REPLAY, Signer, signing_timestamp

PYMAVLINK = importlib.metadata.version("pymavlink")
KEY = hashlib.sha256(b"touchdownd signing defect test key").digest()
LINK_ID = 3  # the genuine sender's link id: in clear text in every frame it signs
FAR_FUTURE = MAX_TIMESTAMP - 1000  # ticks (10 µs since 2015): about the year 2104
GONE = (
    f"pymavlink {PYMAVLINK}: %s. The signing defect documented in touchdownd/vehicle/signing.py seems "
    "fixed upstream: re-read MAVLink.check_signature in the installed dialect; if it compares the signature "
    "before it stores the stream's timestamp, the workaround may be dropped (or kept: it costs nothing)."
)


def genuine_sender() -> Any:
    """The autopilot (system 1, component 1), signing with the key; its timestamp is now."""
    m = mavlink2.MAVLink(None, 1, 1)
    m.signing.secret_key = KEY
    m.signing.sign_outgoing = True
    m.signing.link_id = LINK_ID
    m.signing.timestamp = signing_timestamp(time.time())
    return m


def heartbeat(m: Any) -> bytes:
    """The genuine sender's next HEARTBEAT (custom mode 5), signed: its timestamp one tick on."""
    buf = bytes(m.heartbeat_encode(2, 3, 129, 5, 4).pack(m))
    m.seq = (m.seq + 1) % 256
    return buf


def unsigned_heartbeat() -> bytes:
    """A HEARTBEAT "from" system 1, component 1 in another mode (custom mode 17), unsigned."""
    m = mavlink2.MAVLink(None, 1, 1)
    return bytes(m.heartbeat_encode(2, 3, 129, 17, 4).pack(m))


def forged_heartbeat(timestamp: int = FAR_FUTURE, link_id: int = LINK_ID) -> bytes:
    """What anyone can make without the key: a HEARTBEAT "from" 1/1 with the signed flag, a valid CRC
    (no secret in it), the genuine stream's link id, ``timestamp`` (ticks) and six zero bytes as signature."""
    plain = bytearray(unsigned_heartbeat())
    plain[2] |= 0x01  # MAVLINK_IFLAG_SIGNED
    crc = x25crc(bytes(plain[1:-2]))
    crc.accumulate(bytes((mavlink2.MAVLink_heartbeat_message.crc_extra,)))
    return bytes(plain[:-2]) + struct.pack("<H", crc.crc) + struct.pack("<BQ", link_id, timestamp)[:7] + bytes(6)


def pymavlink_receiver() -> Any:
    """A pymavlink parser with signing on, set up by pymavlink's own ``mavfile.setup_signing``
    (unsigned frames refused: no ``allow_unsigned_callback``)."""
    rx = mavlink2.MAVLink(None)
    rx.robust_parsing = True  # a refused frame comes back as BAD_DATA with the reason
    mavutil.mavfile.setup_signing(SimpleNamespace(mav=rx), KEY, sign_outgoing=False, link_id=0)
    return rx


def verdict(rx: Any, frame: bytes) -> str:
    """The string "accepted", or pymavlink's reason for refusing ``frame``."""
    msgs = rx.parse_buffer(frame) or []
    assert len(msgs) == 1, msgs
    if msgs[0].get_type() == "BAD_DATA":
        return str(msgs[0].reason)
    return "accepted"


# ----------------------------------------------------------------------------- upstream: the defect
def test_pymavlink_accepts_the_genuine_stream_when_nothing_is_forged():
    """The control: the rig is right, so what the next test sees is the forged frame's doing."""
    rx, ap = pymavlink_receiver(), genuine_sender()
    assert [verdict(rx, heartbeat(ap)) for _ in range(3)] == ["accepted"] * 3
    assert rx.signing.goodsig_count == 3 and rx.signing.badsig_count == 0


def test_pymavlink_rejects_the_genuine_stream_after_one_forged_frame(caplog):
    caplog.set_level(logging.INFO, logger=mavlink2.__name__)  # check_signature says why at INFO
    rx, ap = pymavlink_receiver(), genuine_sender()
    assert verdict(rx, heartbeat(ap)) == "accepted"
    own_timestamp = rx.signing.timestamp
    caplog.clear()
    assert verdict(rx, forged_heartbeat()) == "Invalid signature"  # the forgery itself is refused ...
    stored = rx.signing.stream_timestamps.get((LINK_ID, 1, 1))
    if stored != FAR_FUTURE:  # ... but its timestamp became the stream's newest
        pytest.fail(GONE % f"a frame with a wrong signature no longer sets its stream's timestamp ({stored})")
    assert rx.signing.badsig_count == 1 and caplog.messages == ["sig mismatch"]
    caplog.clear()
    later = [verdict(rx, heartbeat(ap)) for _ in range(3)]
    if "accepted" in later:
        pytest.fail(GONE % f"genuine signed frames after the forged one were accepted ({later})")
    assert later == ["Invalid signature"] * 3 and caplog.messages == ["old timestamp"] * 3
    assert rx.signing.goodsig_count == 1 and rx.signing.badsig_count == 4
    assert rx.signing.timestamp == own_timestamp  # the damage is the stream's: our own clock did not move


def test_pymavlink_a_forged_first_frame_poisons_a_stream_not_seen_yet():
    """The same before the genuine stream's first frame (also what pymavlink before 2.4.48 did:
    there only a new stream's first timestamp was stored, and also before the signature check)."""
    rx, ap = pymavlink_receiver(), genuine_sender()
    assert verdict(rx, forged_heartbeat()) == "Invalid signature"
    first = verdict(rx, heartbeat(ap))
    if first == "accepted":
        pytest.fail(GONE % "the genuine stream's first frame after a forged first frame was accepted")
    assert first == "Invalid signature"


def test_pymavlink_unsigned_frames_do_not_poison():
    """Precisely: it takes the signed flag. An unsigned frame has no timestamp and never reaches
    ``check_signature``; refused (no ``allow_unsigned_callback``), it changes nothing."""
    rx, ap = pymavlink_receiver(), genuine_sender()
    assert verdict(rx, unsigned_heartbeat()) == "Invalid signature" and rx.signing.stream_timestamps == {}
    assert verdict(rx, heartbeat(ap)) == "accepted"


# ----------------------------------------------------------------------------- touchdownd: no defect
def test_touchdownd_signer_accepts_the_genuine_stream_after_the_forged_frame():
    ap = genuine_sender()
    signer = Signer(KEY, 0, signing_timestamp(time.time()), time.time)
    own_timestamp = signer.timestamp
    first = heartbeat(ap)
    assert signer.check(first) == OK
    assert signer.check(forged_heartbeat()) == BAD_SIGNATURE
    assert [signer.check(heartbeat(ap)) for _ in range(3)] == [OK] * 3
    assert signer.timestamp < FAR_FUTURE and signer.timestamp >= own_timestamp  # not dragged to the forged one
    assert signer.check(first) == REPLAY  # and replays are still refused
    # a forged first frame of a stream not seen yet does not claim it either
    fresh = Signer(KEY, 0, signing_timestamp(time.time()), time.time)
    assert fresh.check(forged_heartbeat()) == BAD_SIGNATURE
    assert fresh.check(heartbeat(ap)) == OK


def test_touchdownd_link_never_turns_pymavlink_signing_on():
    """The link frames with pymavlink, but with no key in that parser, so ``check_signature`` never runs."""
    assert Link._new_parser().signing.secret_key is None


@pytest.mark.parametrize("path", ["screen", "datagram"])
def test_touchdownd_link_passes_the_genuine_stream_after_the_forged_frame(path):
    ap = genuine_sender()
    link = SignedLink("udpin://127.0.0.1:1", KEY)  # opened only at attach: nothing is bound here
    take = link.screen if path == "screen" else (lambda data: link._inbound_datagram(data, ("127.0.0.1", 9)))
    first = heartbeat(ap)
    assert take(first) == first
    assert take(forged_heartbeat()) == b""
    later = [heartbeat(ap) for _ in range(3)]
    assert [take(f) for f in later] == later
    st = link.stats()
    assert st["drop_bad_signature"] == 1 and st["drop_replay"] == 0 and st["in_passed"] == 4
    assert st["timestamp"] < FAR_FUTURE
