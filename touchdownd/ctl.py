"""``touchdownctl``: talk to a running daemon through its status socket.

touchdownctl status            one status object (JSON)
touchdownctl watch [--rate 2]  a stream of them, one per line
touchdownctl engage [--pad N]  engage a landing (N as NAV_LAND param3)
touchdownctl engage --terrain  engage the landing on unmarked ground (NAV_LAND param3 -1)
touchdownctl abort             abort: hold still, then the fallback mode

A socket that cannot be reached (missing, refused, permission denied, no answer) is one line on
stderr naming the socket and what to do, and exit code 2; an answer with an error, exit code 1.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import stat
import sys

from touchdownd.daemon.status import encode, request

DEFAULT_SOCKET = "/run/touchdownd/status.sock"
TIMEOUT_S = 15.0  # how long a request waits for its answer


def unreachable_message(path: str, err: BaseException) -> str:
    """One line: why the daemon at ``path`` could not be asked, and what to try."""
    if isinstance(err, FileNotFoundError):
        why = "no such socket (is touchdownd running? systemctl status touchdownd; or give --socket)"
    elif isinstance(err, ConnectionRefusedError):
        try:
            is_socket = stat.S_ISSOCK(os.stat(path).st_mode)
        except OSError:
            is_socket = False
        why = (
            "connection refused (a stale socket: touchdownd is not running)"
            if is_socket
            else "not a socket (give the daemon's daemon.status_socket with --socket)"
        )
    elif isinstance(err, PermissionError):
        why = (
            "permission denied (the socket belongs to daemon.socket_group: add this account to that group, "
            "e.g. sudo usermod -aG touchdownd $USER, and log in again; or use sudo)"
        )
    elif isinstance(err, TimeoutError):
        why = f"no answer within {TIMEOUT_S:g} s"
    elif isinstance(err, OSError):
        why = err.strerror or str(err) or type(err).__name__
    else:
        why = str(err) or type(err).__name__
    return f"touchdownctl: cannot reach touchdownd at {path}: {why}"


async def _watch(path: str, rate: float) -> int:
    """Print the daemon's status lines until it closes the stream (1) or our reader goes (| head: 0)."""
    reader, writer = await asyncio.open_unix_connection(path)
    writer.write(encode({"cmd": "watch", "rate_hz": rate}))
    await writer.drain()
    while True:
        line = await reader.readline()
        if not line:
            return 1
        try:
            sys.stdout.write(line.decode())
            sys.stdout.flush()
        except BrokenPipeError:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
            return 0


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
        ans = asyncio.run(request(args.socket, req, timeout_s=TIMEOUT_S))
    except (OSError, TimeoutError) as err:  # ConnectionError (closed without an answer) is an OSError
        print(unreachable_message(args.socket, err), file=sys.stderr)
        return 2
    except ValueError as err:  # an answer that is not JSON: not a touchdownd on that socket
        print(f"touchdownctl: {args.socket}: the answer is not touchdownd's ({err})", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
    print(json.dumps(ans, indent=2))
    if "error" in ans or ans.get("ok") is False:
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
