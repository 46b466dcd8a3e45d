# `touchdownd run`: the vehicle link, ground-station commands, status socket,
# flight recorder and safety limits. Units: m, s, percent.
daemon:
  # MAVSDK connection URL: udpin://127.0.0.1:14540 pairs with mavlink-router on
  # this machine (`[UdpEndpoint] Mode=Normal Address=127.0.0.1 Port=14540`) and
  # listens on loopback only: 0.0.0.0 would take MAVLink (engage, abort) from
  # every interface. A link from another host must name that interface's own
  # address and be allowed in the systemd unit (IPAddressAllow). Also udpout://,
  # tcpin://, tcpout://, serial:///dev/ttyAMA0:921600
  connection: udpin://127.0.0.1:14540
  connect_timeout_s: 30.0
  # touchdownd is this MAVLink component; a ground station engages it with
  # COMMAND_LONG MAV_CMD_NAV_LAND (21) addressed to this component and aborts
  # with MAV_CMD_USER_1 (31010). A NAV_LAND to component 0 (a ground station's
  # "land now" to the whole vehicle) is the autopilot's: touchdownd ignores
  # it. Only these source system ids are obeyed.
  component_id: 191
  allowed_systems: [255]
  gimbal_protocol: v2        # v2: GIMBAL_MANAGER_SET_PITCHYAW; mount: DO_MOUNT_CONTROL
  # Who finishes the landing after touchdownd's commit (aligned over the pad,
  # low): touchdownd (default) asks for the autopilot's LAND, a blind vertical
  # descent; precland streams MAVLink LANDING_TARGET (angle-only,
  # MAV_FRAME_BODY_FRD, one per fresh pad detection, from the policy's
  # alignment over the pad on) so that the autopilot's precision landing steers
  # the last metres onto the pad. ArduPilot: the commit is LAND; it needs
  # PLND_ENABLED 1, PLND_TYPE 1 (MAVLink), a downward rangefinder
  # (RNGFNDn_ORIENT 25: touchdownd sends no distance), and PLND_STRICT 0 is
  # advised (a lost target: land vertically, as the plain commit does);
  # touchdownd reads PLND_ENABLED/PLND_TYPE at start and at each engage. PX4:
  # the commit is PRECLAND, asked for only when PX4's landing_target_estimator
  # (started in etc/extras.txt, LTEST_SENS_ROT 2, a downward rangefinder) has
  # echoed an estimate within the last second; see sitl/px4-touchdownd.params.
  # Otherwise touchdownd commits with the plain LAND and says why by
  # STATUSTEXT. See sitl/copter-precland.parm and docs/px4.md.
  commit: touchdownd
  # NAV_LAND param3 = N lands on pads[N-1]; 0 (or an empty list) on `pad`
  pads: [visual-concentric, ir-active, ir-passive]
  status_socket: /run/touchdownd/status.sock
  socket_group: ""           # e.g. touchdownd: the socket is mode 0660 for this group
  camera:
    source: /dev/video0      # V4L2 device, URL/file OpenCV opens, or a GStreamer pipeline with '!'
    model: generic-1080p     # a camera in cameras.yaml
    zoom_control: false      # true: MAV_CMD_SET_CAMERA_ZOOM; false: fixed_zoom
    zoom_component: 1        # 1: the autopilot's camera driver (ArduPilot CAMn_TYPE); 100: a MAVLink camera
    fixed_zoom: 1.0
    retry_s: 2.0
    # capture -> arrival (s): a frame's time is its arrival minus this. null: V4L2
    # buffer timestamps where the driver gives plausible ones, else a default per
    # source kind (V4L2 0.05, http(s) MJPEG 0.15, rtsp/rtp/udp 0.3, GStreamer 0.1,
    # file 0). Defaults only: measure your camera (e.g. film a clock) and set it.
    latency_s: null
    # +- uncertainty of that capture time (s); null: max(latency / 2, one frame
    # period). A detection whose frame may straddle a gimbal/heading move larger
    # than the pad's own angular size within it is not used (docs/architecture.md).
    latency_jitter_s: null
  recorder:
    dir: /var/lib/touchdownd/flights
    keep: 50
  safety:
    telemetry_timeout_s: 1.0
    camera_timeout_s: 2.0
    gimbal_timeout_s: 1.0
    engage_timeout_s: 5.0
    hold_s: 2.0
    max_distance_m: 200.0
    min_altitude_m: -1.0
    max_altitude_m: 150.0
    max_duration_s: 900.0
    min_battery_pct: 20.0
    handover_mode: GUIDED     # PX4: OFFBOARD
    land_mode: LAND
    fallback_mode: LOITER     # after a fault's hold: LOITER, RTL, LAND, or "" to stay stopped (PX4: HOLD)
    worker_timeout_s: 2.0
    # every mode change touchdownd asks for must show in the heartbeat: it is
    # sent again every mode_retry_s and has failed (reported) after mode_confirm_s
    mode_retry_s: 0.5
    mode_confirm_s: 3.0
    # the flight modes an engage (ground station, status socket, RC switch) is
    # taken from, e.g. [LOITER, POSHOLD, ALT_HOLD]; [] = any. Required with an RC switch
    engage_modes: []
  # engaging without a ground station: a switch on the pilot's transmitter
  # (docs/ground-stations.md). The autopilot must not use that channel itself
  # (ArduPilot: RCn_OPTION 0, not FLTMODE_CH).
  engage:
    rc_channel: 0              # 0 = off; 1..18: the switch's RC channel (RC_CHANNELS)
    rc_bands:                  # PWM (µs) [low, high] of each switch position; must not overlap
      idle: [800, 1300]        # off (not `off:`: YAML reads that as false)
      land: [1400, 1600]       # engages when it follows idle (edge-triggered)
      abort: [1700, 2200]      # the ground station's abort: zero velocity, then fallback_mode
    rc_hold_s: 0.3             # a position counts once it held this long ...
    rc_hold_messages: 3        # ... and this many consecutive RC_CHANNELS
    rc_stale_s: 0.5            # RC data older than this is none: the switch must pass through idle again
    rc_rate_hz: 10.0           # RC_CHANNELS asked of the autopilot
    rc_pad: 0                  # what "land" lands on, as NAV_LAND param3 (-1: unmarked ground)
