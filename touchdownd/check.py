"""``touchdownd check``: the configuration, and every device and path it names, tried as ``run`` would.

One line per problem, each naming the configuration key, its value and what is wrong with it
(``daemon.camera.source = '/dev/video4': no such device``); ``ok`` when there is none. What is tried:

* the configuration loads (the packaged defaults, ``/etc/touchdownd/touchdownd.yaml``, ``--config``):
  a file that is missing, unreadable, not YAML or not the schema is one line, and nothing else can
  be checked then;
* ``daemon.connection``: a URL MAVSDK takes; ``udpin://``/``tcpin://`` (``udp://``): the port can be
  bound on that address now (nothing else holds it: not another touchdownd, not mavlink-router);
  ``udpout://``: the host resolves; ``tcpout://`` (``tcp://``): something accepts a connection there;
  ``serial://``: the device exists, is a terminal this user may open, at a rate the system knows;
  ``psdk://``: the bridge's socket accepts a connection;
* ``daemon.camera.source`` and, when enabled, ``daemon.geometric.source``: opened through the
  daemon's own camera adapter, and one frame read within ``timeout_s`` (a ``psdk://`` source: the
  bridge's video socket accepts a connection);
* ``daemon.status_socket`` (``check_socket_path``: the directory, the group, no daemon on it);
* ``daemon.recorder.dir``: a directory this user can write in (or create);
* ``daemon.signing.key_file`` (``load_key``: present, private, a key) and ``timestamp_file``'s
  directory, when signing is configured;
* ``daemon.classifier.model`` (the shipped model when ""), when the classifier is enabled: it loads.

Run it as the service's user with the service stopped (a running daemon holds the MAVLink port,
the status socket and the camera): ``sudo systemctl stop touchdownd; sudo -u touchdownd touchdownd
check``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import stat
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from touchdownd.config import Config, ConfigError, load_config

DEFAULT_TIMEOUT_S = 10.0  # how long a camera may take to deliver its first frame (an RTSP stream: seconds)
SERIAL_HINT = "add the user to group dialout"
VIDEO_HINT = "add the user to group video"


def _nearest_dir_problem(key: str, value: str) -> str | None:
    """Why ``value`` (a directory to write in, made if missing) cannot be used, or None."""
    p = Path(value)
    ancestor = p
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        return f"{key} = {value!r}: {str(ancestor)!r} is not a directory"
    if not os.access(ancestor, os.W_OK | os.X_OK):
        verb = "cannot write in" if ancestor == p else "cannot create it in"
        return f"{key} = {value!r}: {verb} {str(ancestor)!r} (permission denied for uid {os.geteuid()})"
    return None


def _unix_socket_problem(key: str, value: str, path: str, what: str) -> str | None:
    """Why nothing serves ``path`` (a Unix socket ``what`` should be listening on), or None."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return f"{key} = {value!r}: {path} does not exist (is {what} running?)"
    except OSError as e:
        return f"{key} = {value!r}: {path}: {e.strerror}"
    if not stat.S_ISSOCK(mode):
        return f"{key} = {value!r}: {path} is not a socket"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(2.0)
        try:
            s.connect(path)
        except OSError as e:
            return f"{key} = {value!r}: {path}: {e.strerror or e} (is {what} running?)"
    return None


def _serial_problem(key: str, url: str, dev: str, baud: str | None) -> str | None:
    import termios

    try:
        mode = os.stat(dev).st_mode
    except FileNotFoundError:
        return f"{key} = {url!r}: serial device {dev} does not exist (is the UART enabled?)"
    if not stat.S_ISCHR(mode):
        return f"{key} = {url!r}: {dev} is not a character device"
    try:
        fd = os.open(dev, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK | os.O_CLOEXEC)
    except PermissionError:
        return f"{key} = {url!r}: {dev}: permission denied ({SERIAL_HINT})"
    except OSError as e:
        return f"{key} = {url!r}: {dev}: {e.strerror}"
    try:
        if not os.isatty(fd):
            return f"{key} = {url!r}: {dev} is not a serial port (not a terminal)"
        if baud is not None and not hasattr(termios, f"B{int(baud)}"):
            return f"{key} = {url!r}: {baud} baud is not a rate this system's serial driver takes (e.g. 921600)"
    finally:
        os.close(fd)
    return None


def connection_problem(url: str, vehicle: str = "mavlink", key: str = "daemon.connection") -> str | None:
    """Why the daemon could not use ``url`` now (module docstring), or None."""
    if vehicle == "psdk":
        from touchdownd.psdk.vehicle import socket_path

        try:
            path = socket_path(url)
        except ValueError as e:
            return f"{key} = {url!r}: {str(e).removeprefix(f'connection {url!r}: ')}"
        return _unix_socket_problem(key, url, path, "the PSDK bridge (touchdownd-psdk)")
    from touchdownd.vehicle.port import _NET, _SERIAL, BadConnectionUrl, check_connection_url

    try:
        check_connection_url(url)
    except BadConnectionUrl as e:
        return f"{key} = {url!r}: {str(e).removeprefix(f'connection {url!r}: ')}"
    m = _SERIAL.match(url)
    if m:
        return _serial_problem(key, url, m.group("dev"), m.group("baud"))
    m = _NET.match(url)
    if m is None:  # check_connection_url took it: one of the two
        return None
    scheme, host, port = m.group(1), m.group("host"), int(m.group("port"))
    listen = scheme in ("udpin", "udp", "tcpin")
    kind = socket.SOCK_DGRAM if scheme.startswith("udp") else socket.SOCK_STREAM
    try:
        infos = socket.getaddrinfo(host or ("0.0.0.0" if listen else None), port, socket.AF_INET, kind)
    except socket.gaierror as e:
        return f"{key} = {url!r}: host {host!r} does not resolve ({e.strerror})"
    addr = infos[0][4]
    with socket.socket(socket.AF_INET, kind) as s:
        if listen:
            try:
                s.bind(addr)
            except OSError as e:
                why = e.strerror or str(e)
                if e.errno == 98:  # EADDRINUSE
                    why += ": another touchdownd (systemctl stop touchdownd) or another program listens there"
                elif e.errno == 99:  # EADDRNOTAVAIL
                    why += ": not an address of this machine"
                return f"{key} = {url!r}: cannot listen on {host or '0.0.0.0'}:{port} ({why})"
        elif kind == socket.SOCK_STREAM:  # tcpout://, tcp://: MAVSDK would keep retrying in silence
            s.settimeout(3.0)
            try:
                s.connect(addr)
            except OSError as e:
                return f"{key} = {url!r}: nothing accepts a connection at {host}:{port} ({e.strerror or e})"
    return None


@contextlib.contextmanager
def _quiet_camera_logs() -> Iterator[None]:
    """The camera adapter's warnings and OpenCV's own would add lines of their own; the check says it once."""
    import cv2

    lg = logging.getLogger("touchdownd.daemon.camera")
    was = lg.disabled
    lg.disabled = True
    level = None
    with contextlib.suppress(AttributeError):
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        lg.disabled = was
        if level is not None:
            cv2.utils.logging.setLogLevel(level)


def _gstreamer_available() -> bool:
    import cv2

    for line in cv2.getBuildInformation().splitlines():
        if line.strip().startswith("GStreamer:"):
            return "YES" in line
    return False


def camera_problem(key: str, source: str, timeout_s: float, clock: Callable[[], float] = time.monotonic) -> str | None:
    """Why the camera ``source`` gives no frame (opened as ``touchdownd run`` opens it), or None."""
    from touchdownd.daemon.camera import CameraUnavailable, OpenCVCamera

    if not source:
        return f"{key} = '': no camera source (a device, URL, file or GStreamer pipeline)"
    if source.startswith("psdk://"):
        return _unix_socket_problem(key, source, source[len("psdk://") :], "the PSDK bridge (touchdownd-psdk)")
    dev = f"/dev/video{source}" if source.isdigit() else source
    if dev.startswith("/dev/"):
        try:
            mode = os.stat(dev).st_mode
        except FileNotFoundError:
            return f"{key} = {source!r}: no such device ({dev}: is the camera plugged in? v4l2-ctl --list-devices)"
        if not stat.S_ISCHR(mode):
            return f"{key} = {source!r}: {dev} is not a device"
        if not os.access(dev, os.R_OK | os.W_OK):
            return f"{key} = {source!r}: {dev}: permission denied ({VIDEO_HINT})"
    if "!" in source and not _gstreamer_available():
        return f"{key} = {source!r}: a GStreamer pipeline, but this OpenCV was built without GStreamer"
    with _quiet_camera_logs():
        try:
            cam = OpenCVCamera(source, key, retry_s=max(timeout_s, 0.1) + 1.0)
        except CameraUnavailable as e:
            return f"{key} = {source!r}: {str(e).removeprefix(f'camera {source!r}: ')}"
        cam.start()
        try:
            end = clock() + timeout_s
            while cam.latest() is None and clock() < end:
                time.sleep(0.05)
            frame = cam.latest()
            error = cam.status().error
        finally:
            cam.close()
    if frame is not None:
        return None
    if error.startswith(f"cannot open {source}"):
        return f"{key} = {source!r}: cannot be opened"
    return f"{key} = {source!r}: no frame within {timeout_s:g} s{f' ({error})' if error else ''}"


def _signing_problems(cfg: Config) -> Iterator[str]:
    from touchdownd.vehicle.signed_link import SigningKeyError, load_key

    sg = cfg.daemon.signing
    if not sg.key_file:
        return
    try:
        load_key(sg.key_file)
    except SigningKeyError as e:
        yield f"daemon.signing.key_file = {sg.key_file!r}: {e}"
    if sg.timestamp_file:
        p = os.path.expandvars(sg.timestamp_file)
        problem = _nearest_dir_problem("daemon.signing.timestamp_file", str(Path(p).parent))
        if problem is not None:
            yield problem


def _classifier_problem(cfg: Config) -> str | None:
    from touchdownd.perception.classifier import DEFAULT_MODEL, TerrainClassifier

    c = cfg.daemon.classifier
    if not c.enabled:
        return None
    try:
        TerrainClassifier(c.model or None, edgetpu=False, threads=1)
    except (FileNotFoundError, ValueError, RuntimeError) as e:
        return f"daemon.classifier.model = {c.model or str(DEFAULT_MODEL)!r}: {e}"
    return None


def _socket_path_problem(cfg: Config) -> str | None:
    from touchdownd.daemon.status import check_socket_path

    try:
        check_socket_path(cfg.daemon.status_socket, cfg.daemon.socket_group)
    except ValueError as e:  # it names the key (daemon.status_socket or daemon.socket_group) itself
        return str(e)
    return None


def device_problems(cfg: Config, timeout_s: float = DEFAULT_TIMEOUT_S) -> Iterator[str]:
    """Every problem with what ``cfg`` names (module docstring), one line each, in the order tried."""
    dm = cfg.daemon
    checks: list[tuple[str, Callable[[], Any]]] = [
        ("daemon.connection", lambda: connection_problem(dm.connection, dm.vehicle)),
        ("daemon.camera.source", lambda: camera_problem("daemon.camera.source", dm.camera.source, timeout_s)),
    ]
    if dm.geometric.enabled:
        checks.append(
            (
                "daemon.geometric.source",
                lambda: camera_problem("daemon.geometric.source", dm.geometric.source, timeout_s),
            )
        )
    checks += [
        ("daemon.status_socket", lambda: _socket_path_problem(cfg)),
        ("daemon.recorder.dir", lambda: _nearest_dir_problem("daemon.recorder.dir", dm.recorder.dir)),
        ("daemon.signing", lambda: list(_signing_problems(cfg))),
        ("daemon.classifier.model", lambda: _classifier_problem(cfg)),
    ]
    for key, check in checks:
        try:
            out = check()
        except Exception as e:  # a device that fails in a way not foreseen: still one line, and the rest go on
            yield f"{key}: could not be checked ({type(e).__name__}: {e})"
            continue
        if isinstance(out, list):
            yield from out
        elif out is not None:
            yield out


def check(config: str | None, timeout_s: float = DEFAULT_TIMEOUT_S, say: Callable[[str], None] = print) -> int:
    """``touchdownd check``: ``say`` each problem, or ``ok``; 0 only when there is none, else 1."""
    try:
        cfg = load_config(config)
    except ConfigError as e:
        say(str(e))
        return 1
    problems = 0
    for line in device_problems(cfg, timeout_s):
        say(line)
        problems += 1
    if problems:
        return 1
    say("ok")
    return 0
