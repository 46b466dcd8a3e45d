#!/usr/bin/env bash
# One touchdownd landing against ArduPilot Copter SITL, in a private network
# namespace where only loopback exists (SITL listens on 0.0.0.0).
#
#   sitl/run-ardupilot.sh [--gcs PORT] [--pilot-takeover-s S] [--commit touchdownd|precland] [fly.py options...]
#
# --gcs PORT: rehearse with your own ground station. SITL's MAVLink (a port of
# its own, SERIAL6) is relayed out of the namespace to UDP 127.0.0.1:PORT on
# this machine, where QGroundControl (UDP 14550, automatic) or
# `mavproxy.py --master udpin:127.0.0.1:PORT` listens; the namespace keeps no
# interface but loopback (touchdownd/sitl/gcs_relay.py: Unix sockets carry the
# datagrams). fly.py then takes off, hands over in LOITER, starts touchdownd
# and waits for your engage (--engage gcs, unless --engage is given).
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
    gcs_port="" engage_given=0 rest=()
    while (($#)); do
        case "$1" in
            --gcs) gcs_port="${2:-}"; shift; (($#)) && shift ;;
            --gcs=*) gcs_port="${1#--gcs=}"; shift ;;
            *) [[ "$1" == --engage || "$1" == --engage=* ]] && engage_given=1
               rest+=("$1"); shift ;;
        esac
    done
    if [[ -z "$gcs_port" ]]; then
        exec "${ns[@]}" env TOUCHDOWND_IN_NETNS=1 ARDUPILOT_SITL="$bin" PYTHON="$python" "$0" ${rest[@]+"${rest[@]}"}
    fi
    if ! [[ "$gcs_port" =~ ^[0-9]+$ ]] || ((gcs_port < 1 || gcs_port > 65535)); then
        echo "run-ardupilot.sh: --gcs $gcs_port: expected a UDP port 1..65535 (QGroundControl listens on 14550)" >&2
        exit 2
    fi
    relay_dir="$(mktemp -d /tmp/touchdownd-gcs.XXXXXX)"
    PYTHONPATH="$repo${PYTHONPATH:+:$PYTHONPATH}" "$python" -m touchdownd.sitl.gcs_relay host \
        --dir "$relay_dir" --port "$gcs_port" &
    relay=$!
    trap 'kill $relay 2>/dev/null || true; wait $relay 2>/dev/null || true; rm -rf "$relay_dir"' EXIT
    ((engage_given)) || rest+=(--engage gcs)
    echo "run-ardupilot.sh: SITL's MAVLink goes to UDP 127.0.0.1:$gcs_port (your ground station listens there)" >&2
    status=0
    "${ns[@]}" env TOUCHDOWND_IN_NETNS=1 TOUCHDOWND_GCS_DIR="$relay_dir" ARDUPILOT_SITL="$bin" PYTHON="$python" \
        "$0" "${rest[@]}" || status=$?
    exit "$status"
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
gcs_serial=() relay=""
if [[ -n "${TOUCHDOWND_GCS_DIR:-}" ]]; then
    # the user's ground station: SITL's SERIAL6 as a MAVLink UDP client to the relay on loopback
    printf 'SERIAL6_PROTOCOL 2\n' > "$work/gcs.parm"
    defaults="$defaults,$work/gcs.parm"
    gcs_serial=(--serial6 udpclient:127.0.0.1:14550)
    PYTHONPATH="$repo${PYTHONPATH:+:$PYTHONPATH}" "$python" -m touchdownd.sitl.gcs_relay ns \
        --dir "$TOUCHDOWND_GCS_DIR" --listen 127.0.0.1:14550 &
    relay=$!
fi
"$bin" --model + --speedup 1 --defaults "$defaults" -I0 --home "$home" --wipe ${gcs_serial[@]+"${gcs_serial[@]}"} \
    > "$work/arducopter.log" 2>&1 &
sitl=$!
trap 'kill $sitl $relay 2>/dev/null || true; wait $sitl $relay 2>/dev/null || true' EXIT
for _ in $(seq 100); do   # SITL opens its TCP ports after a moment
    (exec 3<>/dev/tcp/127.0.0.1/5760) 2>/dev/null && break
    sleep 0.1
done
cd "$repo"
PYTHONPATH="$repo${PYTHONPATH:+:$PYTHONPATH}" "$python" -m touchdownd.sitl.fly --workdir "$work/fly" --sitl-logs "$work/logs" "$@"
