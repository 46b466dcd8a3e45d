# /etc/touchdownd/touchdownd.yaml: this vehicle's settings (systemd/install.sh wrote it).
#
# touchdownd reads the packaged defaults first, then this file over them,
# section by section: set only what differs on this vehicle. Every key, its
# unit and its bounds: the configuration reference (docs/configuration.md), or
# the defaults themselves in the installed package:
#   /opt/touchdownd/venv/bin/python -c "import touchdownd.config as c; print(c.CONFIG_DIR)"
#
# The lines below that are '#' then a key (`#daemon:`, `#  connection: ...`)
# are examples: remove the '#' to use one, and keep the spaces after it (the
# indentation). After an edit, as the service's user with the service stopped
# (it holds the port, the socket and the camera):
#   sudo systemctl stop touchdownd
#   sudo -u touchdownd touchdownd check      # one line per problem, or ok
#   sudo systemctl start touchdownd
#
#daemon:
  # The autopilot link. mavlink-router on this machine sending to
  # 127.0.0.1:14540 (docs/install.md) is the default; or the UART directly:
  # serial:///dev/serial0:921600 (the autopilot's SERIALn_BAUD 921).
#  connection: udpin://127.0.0.1:14540
  # ground-station system ids whose commands are obeyed (MAVProxy, QGC: 255)
#  allowed_systems: [255]
  # The camera: a V4L2 device, an RTSP/HTTP URL (an IP camera: allow its
  # address with install.sh --allow-ip), a file, or a GStreamer pipeline.
  # model: one of the cameras of the packaged cameras.yaml (or your own
  # under a top-level `cameras:` section).
#  camera:
#    source: /dev/video0
#    model: generic-1080p
    # capture -> arrival (s), measured on this camera (null: a default per kind)
#    latency_s: null
  # the safety limits (m, percent), and on PX4 its own mode names
#  safety:
#    handover_mode: GUIDED      # PX4: OFFBOARD
#    fallback_mode: LOITER      # PX4: HOLD
#    max_distance_m: 200.0
#    max_altitude_m: 150.0
#    min_battery_pct: 20.0
  # MAVLink 2 signing (docs/signing.md): "" = off
#  signing:
#    key_file: ""
# the pad to land on when the ground station names none (a pad of the packaged pads.yaml)
#pad: visual-concentric
