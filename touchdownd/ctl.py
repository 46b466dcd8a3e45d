"""``touchdownctl``: talk to a running daemon through its status socket.

touchdownctl status            one status object (JSON)
touchdownctl watch [--rate 2]  a stream of them, one per line
touchdownctl engage [--pad N]  engage a landing (N as NAV_LAND param3)
touchdownctl engage --terrain  engage the landing on unmarked ground (NAV_LAND param3 -1)
touchdownctl abort             abort: hold still, then the fallback mode
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys

from touchdownd.daemon.status import encode, request

DEFAULT_SOCKET = "/run/touchdownd/status.sock"


async def _watch(path: str, rate: float) -> int:
    reader, writer = await asyncio.open_unix_connection(path)
    writer.write(encode({"cmd": "watch", "rate_hz": rate}))
    await writer.drain()
    while True:
        line = await reader.readline()
        if not line:
            return 1
        sys.stdout.write(line.decode())
        sys.stdout.flush()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="touchdownctl", description="Query and control a running touchdownd.")
    p.add_argument("--socket", default=DEFAULT_SOCKET)
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("status")
    w = sub.add_parser("watch")
    w.add_argument("--rate", type=float, default=2.0, help="updates per second")
    e = sub.add_parser("engage")
    which = e.add_mutually_exclusive_group()
    which.add_argument("--pad", type=int, default=0)
    which.add_argument("--terrain", action="store_true", help="land on unmarked ground (needs a classifier and depth)")
    sub.add_parser("abort")
    args = p.parse_args(argv)
    try:
        if args.cmd == "watch":
            return asyncio.run(_watch(args.socket, args.rate))
        req: dict[str, object] = {"cmd": args.cmd}
        if args.cmd == "engage" and args.terrain:
            req["terrain"] = True
        elif args.cmd == "engage":
            req["pad"] = args.pad
        ans = asyncio.run(request(args.socket, req, timeout_s=15.0))
    except (FileNotFoundError, ConnectionRefusedError) as err:
        print(f"touchdownctl: cannot reach touchdownd at {args.socket}: {err.strerror or err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
    print(json.dumps(ans, indent=2))
    if "error" in ans or ans.get("ok") is False:
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
