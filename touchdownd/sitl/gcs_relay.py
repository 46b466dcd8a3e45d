"""``sitl/run-ardupilot.sh --gcs PORT``: the user's own ground station on the SITL rehearsal.

SITL (and everything talking to it) runs in a private network namespace where only loopback
exists, because SITL listens on 0.0.0.0 (``sitl/README.md``). This relay carries one MAVLink
link out of it without giving the namespace a network interface (a veth would expose every
SITL port to the host): MAVLink datagrams cross between the namespaces through a pair of Unix
datagram sockets in a directory both can see (a Unix socket is a file, not part of a network
namespace).

* ``ns`` side (inside the namespace): listens on UDP ``--listen`` (127.0.0.1:14550), where SITL's
  ``--serial6 udpclient:127.0.0.1:14550`` sends (SERIAL6_PROTOCOL 2, a MAVLink 2 port of its
  own); what arrives goes to the host side, what comes back goes to SITL's address.
* ``host`` side (in the host's namespace): sends what SITL says to UDP 127.0.0.1:``--port``,
  where a ground station listens as it does for a vehicle (QGroundControl's automatic UDP
  14550; ``mavproxy.py --master udpin:127.0.0.1:14550``), and carries its answers back.

Each side binds ``DIR/ns.sock`` or ``DIR/host.sock`` and sends to the other's; a datagram is one
MAVLink frame (or several), never split or merged. Runs until SIGTERM / SIGINT.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import select
import signal
import socket
import sys
from pathlib import Path

MAX_DATAGRAM = 65536


def _unix(directory: Path, side: str) -> socket.socket:
    path = directory / f"{side}.sock"
    with contextlib.suppress(FileNotFoundError):
        path.unlink()
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(str(path))
    return s


def relay(side: str, directory: Path, udp: tuple[str, int], stop: list[bool]) -> None:
    """Relay until ``stop[0]``: ``side`` "ns" listens on ``udp``; "host" sends to ``udp``."""
    other = str(directory / ("host.sock" if side == "ns" else "ns.sock"))
    u = _unix(directory, side)
    net = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    if side == "ns":
        net.bind(udp)
        peer: tuple[str, int] | None = None  # SITL's address, from its first datagram
    else:
        net.bind(("127.0.0.1", 0))
        peer = udp
    try:
        while not stop[0]:
            ready, _, _ = select.select([u, net], [], [], 0.2)
            for s in ready:
                data, addr = s.recvfrom(MAX_DATAGRAM)
                with contextlib.suppress(OSError):  # the other side not up (yet), or the GCS not listening
                    if s is net:
                        if side == "ns":
                            peer = addr
                        u.sendto(data, other)
                    elif peer is not None:
                        net.sendto(data, peer)
    finally:
        u.close()
        net.close()
        with contextlib.suppress(FileNotFoundError):
            (directory / f"{side}.sock").unlink()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="touchdownd-gcs-relay", description=__doc__.split("\n\n")[0])
    p.add_argument("side", choices=("ns", "host"))
    p.add_argument("--dir", required=True, help="the directory of the two Unix sockets")
    p.add_argument("--listen", default="127.0.0.1:14550", help="ns: where SITL's SERIAL6 sends (HOST:PORT)")
    p.add_argument("--port", type=int, default=14550, help="host: the ground station's UDP port on 127.0.0.1")
    a = p.parse_args(argv)
    if a.side == "ns":
        host, _, port = a.listen.rpartition(":")
        udp = (host or "127.0.0.1", int(port))
    else:
        udp = ("127.0.0.1", a.port)
    if not 1 <= udp[1] <= 65535:
        p.error(f"port {udp[1]}: expected 1..65535")
    stop = [False]

    def end(*_: object) -> None:
        stop[0] = True

    signal.signal(signal.SIGTERM, end)
    signal.signal(signal.SIGINT, end)
    try:
        relay(a.side, Path(a.dir), udp, stop)
    except OSError as e:
        print(f"touchdownd-gcs-relay ({a.side}): {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
