#!/usr/bin/env bash
# Install touchdownd as a systemd service from a wheel (docs/install.md).
#
#   sudo systemd/install.sh [--wheel FILE] [--allow-ip CIDR]... [--pip-args ARGS] [--python PY]
#   systemd/install.sh --root DIR ...        # lay the files down under DIR (tests, images)
#
# What it does (each step is safe to run again, e.g. to upgrade):
#  1. the wheel: --wheel FILE, or one built here from this source tree (pip wheel);
#  2. the system user `touchdownd` (groups video, dialout), unless it exists (skipped under --root);
#  3. a venv at /opt/touchdownd/venv and the wheel installed into it (pip; by default
#     --only-binary=:all:, so every dependency comes as a wheel and no compiler is needed);
#  4. /usr/local/bin/touchdownd and /usr/local/bin/touchdownctl: links into the venv, so the
#     service's user and the operator have both on PATH;
#  5. the unit /etc/systemd/system/touchdownd.service; with --allow-ip (repeatable) the drop-in
#     touchdownd.service.d/ip-allow.conf letting the daemon reach those addresses (an IP camera,
#     a MAVLink peer elsewhere), which the unit's IPAddressDeny=any blocks otherwise;
#  6. /etc/touchdownd (root:touchdownd 0750) and /etc/touchdownd/touchdownd.yaml from the
#     commented template systemd/touchdownd.yaml, only if there is none (yours is kept);
#  7. /var/lib/touchdownd and /run/touchdownd (with /etc/tmpfiles.d/touchdownd.conf, so the
#     latter comes back at boot), and the two documentation pages under
#     /usr/local/share/doc/touchdownd (the unit's Documentation=);
#  8. systemctl daemon-reload (not under --root). It does not enable or start the service:
#     edit the settings, run `sudo -u touchdownd touchdownd check`, then enable it.
#
# --pip-args ARGS replaces --only-binary=:all: (e.g. "--only-binary=:all: --no-index
# --find-links /media/usb/wheels" on a vehicle without internet); --python PY makes the venv
# with PY (default python3). A source tree is only read to build the wheel: never copied.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
src=$(dirname "$here")
root=""
wheel=""
python=python3
pip_args="--only-binary=:all:"
allow=()

usage() {
    sed -n '2,/^set -euo/p' "${BASH_SOURCE[0]}" | sed '$d' | sed 's/^# \{0,1\}//'
}

die() {
    echo "install.sh: $*" >&2
    exit 2
}

while [ $# -gt 0 ]; do
    case "$1" in
        --root) [ $# -ge 2 ] || die "--root needs a directory"; root=$2; shift 2 ;;
        --wheel) [ $# -ge 2 ] || die "--wheel needs a file"; wheel=$2; shift 2 ;;
        --allow-ip) [ $# -ge 2 ] || die "--allow-ip needs an address or CIDR"; allow+=("$2"); shift 2 ;;
        --pip-args) [ $# -ge 2 ] || die "--pip-args needs a value"; pip_args=$2; shift 2 ;;
        --python) [ $# -ge 2 ] || die "--python needs an interpreter"; python=$2; shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) die "unknown option $1 (see --help)" ;;
    esac
done

if [ -n "$root" ]; then
    mkdir -p "$root"
    root=$(cd "$root" && pwd)
elif [ "$(id -u)" -ne 0 ]; then
    die "run it as root (sudo), or give --root DIR"
fi
command -v "$python" >/dev/null || die "$python not found (sudo apt-get install python3-venv)"

# the allow-list: addresses or networks, checked before anything is written
for a in "${allow[@]}"; do
    "$python" -c 'import ipaddress, sys; ipaddress.ip_network(sys.argv[1], strict=False)' "$a" 2>/dev/null \
        || die "--allow-ip $a: not an IPv4/IPv6 address or network (e.g. 192.168.144.0/24)"
    case "$a" in 0.0.0.0/0|::/0) die "--allow-ip $a: that is every address; name the camera's or radio's own" ;; esac
done

prefix=/opt/touchdownd
venv=$prefix/venv
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

if [ -n "$wheel" ]; then
    [ -f "$wheel" ] || die "--wheel $wheel: no such file"
    case "$wheel" in *.whl) ;; *) die "--wheel $wheel: not a wheel (.whl)" ;; esac
    wheel=$(cd "$(dirname "$wheel")" && pwd)/$(basename "$wheel")
else
    [ -f "$src/pyproject.toml" ] || die "no --wheel, and no source tree at $src to build one from"
fi

# 2. the user
if [ -z "$root" ]; then
    if ! id touchdownd >/dev/null 2>&1; then
        useradd --system --home-dir /var/lib/touchdownd --shell /usr/sbin/nologin \
            --groups video,dialout --user-group touchdownd
        echo "created the system user touchdownd (groups video, dialout)"
    fi
    owner=(-o root -g touchdownd)
    service=(-o touchdownd -g touchdownd)
else
    owner=()
    service=()
fi

# 3. the venv, the wheel (1: built with the venv's own pip, from this source tree), the package
if [ ! -x "$root$venv/bin/python" ]; then
    "$python" -m venv "$root$venv"
fi
if [ -z "$wheel" ]; then
    # built from a scratch copy of what an sdist holds, so the clone gets no root-owned build/
    echo "building the wheel from $src"
    mkdir -p "$tmp/src"
    cp -r "$src/pyproject.toml" "$src/README.md" "$src/touchdownd" "$tmp/src/"
    find "$tmp/src" -name __pycache__ -prune -exec rm -rf {} +
    "$root$venv/bin/python" -m pip wheel --quiet --disable-pip-version-check --no-deps --wheel-dir "$tmp" "$tmp/src"
    wheel=$(ls "$tmp"/touchdownd-*.whl)
fi
# shellcheck disable=SC2086  # pip_args: several options on purpose
"$root$venv/bin/python" -m pip install --quiet --disable-pip-version-check $pip_args --force-reinstall --no-deps "$wheel"
# the wheel's own dependencies only, no extras (plot, terrain, train, ...: tooling, pyproject.toml):
# the vehicle carries what flies
# shellcheck disable=SC2086
"$root$venv/bin/python" -m pip install --quiet --disable-pip-version-check $pip_args "$wheel"
echo "installed $(basename "$wheel") into $venv"

# 4. on PATH
install -d -m 0755 "$root/usr/local/bin"
for exe in touchdownd touchdownctl; do
    [ -x "$root$venv/bin/$exe" ] || die "$venv/bin/$exe missing after the install"
    ln -sfn "$venv/bin/$exe" "$root/usr/local/bin/$exe"
done

# 5. the unit, and the allow-list drop-in
install -d -m 0755 "$root/etc/systemd/system"
install -m 0644 "$here/touchdownd.service" "$root/etc/systemd/system/touchdownd.service"
if [ ${#allow[@]} -gt 0 ]; then
    install -d -m 0755 "$root/etc/systemd/system/touchdownd.service.d"
    {
        echo "# written by systemd/install.sh --allow-ip: addresses touchdownd may exchange IP with besides"
        echo "# localhost (an IP camera, a MAVLink peer elsewhere). docs/install.md, section Cameras."
        echo "[Service]"
        echo "IPAddressAllow=${allow[*]}"
    } >"$root/etc/systemd/system/touchdownd.service.d/ip-allow.conf"
    chmod 0644 "$root/etc/systemd/system/touchdownd.service.d/ip-allow.conf"
    echo "allowed IP with: ${allow[*]}"
fi

# 6. the settings
install -d -m 0750 "${owner[@]}" "$root/etc/touchdownd"
if [ ! -e "$root/etc/touchdownd/touchdownd.yaml" ]; then
    install -m 0640 "${owner[@]}" "$here/touchdownd.yaml" "$root/etc/touchdownd/touchdownd.yaml"
    echo "wrote /etc/touchdownd/touchdownd.yaml (commented: the packaged defaults apply until you set a key)"
else
    echo "kept /etc/touchdownd/touchdownd.yaml"
fi

# 7. state, runtime, documentation
install -d -m 0755 "${service[@]}" "$root/var/lib/touchdownd"
install -d -m 0755 "$root/etc/tmpfiles.d"
echo "d /run/touchdownd 0750 touchdownd touchdownd -" >"$root/etc/tmpfiles.d/touchdownd.conf"
if [ -z "$root" ]; then
    install -d -m 0750 "${service[@]}" /run/touchdownd
fi
install -d -m 0755 "$root/usr/local/share/doc/touchdownd"
for page in install.md troubleshooting.md; do
    if [ -f "$src/docs/$page" ]; then
        install -m 0644 "$src/docs/$page" "$root/usr/local/share/doc/touchdownd/$page"
    fi
done

# 8. systemd
if [ -z "$root" ] && command -v systemctl >/dev/null; then
    systemctl daemon-reload
fi
cat <<EOF
done. Next:
  sudoedit /etc/touchdownd/touchdownd.yaml        # the link, the camera, the pads (docs/install.md)
  sudo -u touchdownd touchdownd check             # one line per problem, or ok
  sudo systemctl enable --now touchdownd
  journalctl -u touchdownd -f
  sudo usermod -aG touchdownd \$USER               # then log in again: touchdownctl status
EOF
