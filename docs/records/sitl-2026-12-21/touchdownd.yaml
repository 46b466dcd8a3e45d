include: [../../../touchdownd/defaults/default.yaml]
daemon:
  connection: tcpout://127.0.0.1:5763
  connect_timeout_s: 30
  allowed_systems: [255]
  status_socket: /run/touchdownd/status.sock
  camera: {source: "http://127.0.0.1:8554/stream.mjpg", model: sitl-wide,
            zoom_control: false, zoom_component: 100, fixed_zoom: 1.0, latency_s: 0.2345, latency_jitter_s: 0.2113}
  recorder: {dir: /var/lib/touchdownd/flights}
  safety: {max_distance_m: 100, max_altitude_m: 60}
  classifier: {enabled: true}
  geometric: {enabled: true, stereo_camera: d455, source: "http://127.0.0.1:8555/stream.mjpg"}
  commit: touchdownd
pad: visual-concentric
cameras:
  sitl-wide:
    kind: wide
    sensor_width_mm: 6.29
    sensor_height_mm: 4.71
    focal_length_mm: 4.5
    resolution: [480, 360]
    processing_resolution: [480, 360]
  d455-depth: {resolution: [640, 360], processing_resolution: [640, 360]}
stereo_cameras:
  d455: {attitude: vehicle}
policy:
  unmarked: {altitude_max_age_s: 0.8, verdict_max_age_s: 1.0, candidate_max_age_s: 1.2}
  recovery: {detection_hold_s: 0.8, detection_lost_s: 1.5}
