#!/usr/bin/env bash
# One touchdownd landing against PX4 SITL (SIH quadrotor, sihsim_quadx: no
# Gazebo), in a private network namespace where only loopback exists (PX4
# listens on 0.0.0.0).
#
#   sitl/run-px4.sh [fly.py options...]   e.g. --seed 3 --pad-north -15 --no-aim
#
# The binary: $PX4_SITL (the px4 executable, or its build directory
# build/px4_sitl_default), else `px4` on PATH. Exit 77 (skip) without one.
# Upstream users build it with `make px4_sitl sihsim_quadx`.
#
# What runs (touchdownd.sitl.fly --autopilot px4 drives it all but PX4):
#   PX4 from a scratch copy of the build's rootfs, with sitl/px4-touchdownd.params
#     applied at boot (PX4_PARAM_<NAME>=<VALUE>: COM_OF_LOSS_T, COM_OBL_RC_ACT,
#     MNT_MODE_IN 4, MNT_MODE_OUT 2, ...);
#   the ground station on PX4's GCS instance (UDP 18570): MIS_TAKEOFF_ALT,
#     take-off, HOLD, aims the camera (after taking gimbal control), engages
#     touchdownd with NAV_LAND to component 191;
#   the gimbal device (touchdownd.sitl.gimbal_device) on the gimbal instance
#     (PX4 sends from 13030 to 13280);
#   the camera bridge (touchdownd.sitl.bridge) on an instance of its own that
#     this script starts (px4-mavlink start -u 14590 -o 14595 -m onboard -f):
#     renders the camera from PX4's pose and the gimbal's; it is also the zoom
#     camera (component 100);
#   landing_target_estimator (PX4's, for --commit precland: the daemon's
#     LANDING_TARGETs into PRECLAND);
#   touchdownd (udpin://127.0.0.1:14540, the offboard instance), handover_mode
#     OFFBOARD, fallback_mode HOLD.
# Prints fly.py's JSON summary (landed, error_m, time_s, mode_sequence); exit 0
# on a landing within 0.5 m (or a clean takeover/abort/failsafe run).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(dirname "$here")"
bin="${PX4_SITL:-$(command -v px4 || true)}"
[[ -n "$bin" && -d "$bin" ]] && bin="$bin/bin/px4"
if [[ -z "$bin" || ! -x "$bin" ]]; then
    echo "run-px4.sh: no PX4 SITL binary (set PX4_SITL to build/px4_sitl_default or its bin/px4, or put px4 on PATH); skipping" >&2
    exit 77
fi
build="$(cd "$(dirname "$bin")/.." && pwd)"
if [[ ! -d "$build/etc" ]]; then
    echo "run-px4.sh: $bin: no $build/etc (ROMFS) beside it: point PX4_SITL at build/px4_sitl_default" >&2
    exit 2
fi
python="${PYTHON:-$repo/.venv/bin/python}"
[[ -x "$python" ]] || python="$(command -v python3)"

if [[ "${TOUCHDOWND_IN_NETNS:-}" != 1 ]]; then
    # re-run inside a new network namespace (root, or an unprivileged user namespace)
    if [[ $EUID -eq 0 ]]; then ns=(unshare --net); else ns=(unshare --net --map-root-user); fi
    exec "${ns[@]}" env TOUCHDOWND_IN_NETNS=1 PX4_SITL="$bin" PYTHON="$python" "$0" "$@"
fi
ip link set lo up

work="$(mktemp -d /tmp/touchdownd-px4.XXXXXX)"
mkdir -p "$work/rootfs"
cp -r "$build/rootfs/." "$work/rootfs/" 2>/dev/null || true
params=()
while read -r name value _; do
    [[ -z "$name" || "$name" == \#* ]] && continue
    params+=("PX4_PARAM_$name=$value")
done < "$here/px4-touchdownd.params"
cd "$work/rootfs"
env "${params[@]}" PX4_SIM_MODEL=sihsim_quadx PX4_SIMULATOR=sihsim "$bin" -d "$build/etc" > "$work/px4.log" 2>&1 &
px4=$!   # px4 itself: ending it frees /tmp/px4-sock-0 for the next run
trap 'kill $px4 2>/dev/null || true; wait $px4 2>/dev/null || true' EXIT
# the camera bridge's own MAVLink instance (as ArduPilot SITL's bridge has a serial port of its own):
# onboard mode with forwarding (the gimbal device's attitude and touchdownd's zoom commands reach it),
# local UDP 14590 sending to 14595; PX4's payload instance (14280 -> 14030) is limited to 4000 B/s
up=0
for _ in $(seq 150); do   # its shell server answers once px4 has started
    if "$build/bin/px4-mavlink" start -u 14590 -o 14595 -r 400000 -f -m onboard > "$work/bridge-link.log" 2>&1; then
        up=1; break
    fi
    sleep 0.2
done
if ((!up)); then
    echo "run-px4.sh: could not start the bridge's MAVLink instance: $(tail -3 "$work/bridge-link.log")" >&2
    exit 1
fi
# PX4's precision landing (daemon.commit: precland) needs its landing target estimator, which only
# IR-LOCK airframes start; on a vehicle: `landing_target_estimator start` in the SD card's etc/extras.txt
if ! "$build/bin/px4-landing_target_estimator" start > "$work/lte.log" 2>&1; then
    echo "run-px4.sh: could not start landing_target_estimator: $(tail -3 "$work/lte.log")" >&2
    exit 1
fi
cd "$repo"
status=0
PYTHONPATH="$repo${PYTHONPATH:+:$PYTHONPATH}" "$python" -m touchdownd.sitl.fly --autopilot px4 \
    --workdir "$work/fly" "$@" || status=$?
echo "run-px4.sh: PX4's console log: $work/px4.log" >&2
exit "$status"
