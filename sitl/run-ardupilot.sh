#!/usr/bin/env bash
# One touchdownd landing against ArduPilot Copter SITL, in a private network
# namespace where only loopback exists (SITL listens on 0.0.0.0).
#
#   sitl/run-ardupilot.sh [--pilot-takeover-s S] [--commit touchdownd|precland] [fly.py options...]
#
# --commit precland (passed on to fly.py, which sets daemon.commit) also loads
# copter-precland.parm on top of copter-touchdownd.parm (PLND_*, a simulated
# downward rangefinder), so the autopilot and touchdownd always agree.
#
# The binary: $ARDUPILOT_SITL, else `arducopter` on PATH. Prints the JSON
# summary of touchdownd.sitl.fly (landed, error_m, time_s, mode_sequence).
# Exit 77 (skip) when there is no SITL binary, 0 on a landing within 0.5 m.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(dirname "$here")"
bin="${ARDUPILOT_SITL:-$(command -v arducopter || true)}"
if [[ -z "$bin" || ! -x "$bin" ]]; then
    echo "run-ardupilot.sh: no ArduPilot SITL binary (set ARDUPILOT_SITL or put arducopter on PATH); skipping" >&2
    exit 77
fi
python="${PYTHON:-$repo/.venv/bin/python}"
[[ -x "$python" ]] || python="$(command -v python3)"

if [[ "${TOUCHDOWND_IN_NETNS:-}" != 1 ]]; then
    # re-run inside a new network namespace (root, or an unprivileged user namespace)
    if [[ $EUID -eq 0 ]]; then ns=(unshare --net); else ns=(unshare --net --map-root-user); fi
    exec "${ns[@]}" env TOUCHDOWND_IN_NETNS=1 ARDUPILOT_SITL="$bin" PYTHON="$python" "$0" "$@"
fi
ip link set lo up

work="$(mktemp -d /tmp/touchdownd-sitl.XXXXXX)"
home="${SITL_HOME:--35.363261,149.165230,584,0}"   # lat,lon,alt,heading (deg)
cd "$work"
defaults="$here/copter-touchdownd.parm"
prev=""
for arg in "$@"; do
    if [[ "$arg" == "--commit=precland" || ( "$prev" == "--commit" && "$arg" == "precland" ) ]]; then
        defaults="$defaults,$here/copter-precland.parm"
    fi
    prev="$arg"
done
"$bin" --model + --speedup 1 --defaults "$defaults" -I0 --home "$home" --wipe \
    > "$work/arducopter.log" 2>&1 &
sitl=$!
trap 'kill $sitl 2>/dev/null || true; wait $sitl 2>/dev/null || true' EXIT
for _ in $(seq 100); do   # SITL opens its TCP ports after a moment
    (exec 3<>/dev/tcp/127.0.0.1/5760) 2>/dev/null && break
    sleep 0.1
done
cd "$repo"
PYTHONPATH="$repo${PYTHONPATH:+:$PYTHONPATH}" "$python" -m touchdownd.sitl.fly --workdir "$work/fly" --sitl-logs "$work/logs" "$@"
