# Marked-pad policy (source §3.7, Fig. 38, Table 4; timers and objectives from
# the author's flight code, SPEC §6). Units: m, s, deg, m/s, deg/s.
policy:
  control_rate_hz: 20
  search:
    static_duration_s: 2.0
    static_tilt_deg: -45.0     # OCR lost the value: forward-and-down
    static_pan_deg: 0.0
    hold_gimbal_at_engage: true  # first static search keeps the operator's aim ("holding the camera still")
    # source: yaw 5 deg/s, tilt 10 deg/s, sweeps of 10 s / 9.5 s, whatever
    # the zoom. Not used here: a 90 deg sweep took 9 s (then rested at the
    # limit), so a pad behind the vehicle took a 72 s turn to come round.
    # These rates (Table 4's yaw clamp, the gimbal's 30 deg/s) apply to a
    # view rate_reference_fov_deg wide (the H20T zoom camera at 1x); a
    # narrower view sweeps that much slower (rates divided, timers
    # multiplied): the same pixel speed, so the same blur, and strips that
    # still overlap. Unequal timers keep the sweeps out of step with the turn.
    yaw_rate_deg_s: 10.0
    tilt_rate_deg_s: 30.0
    down_max_s: 3.4
    up_max_s: 3.2
    rate_reference_fov_deg: 57.0
    # not in the source: after its 2 s hold the static search pans the
    # camera to pan_scan_deg on the side the spin comes to last (left for a
    # clockwise spin; 3 s at zoom 1, slower for a narrower view), the
    # vehicle still; a pad found there is turned to the short way. On 20
    # close starts (seeds 10-29) the median landing took 52.4 s, against
    # 58.4 s without the scan and 58.3 s scanning both ways. A zoomed view
    # scans with its top edge where the zoom-1 view's was (a pad that needs
    # the zoom is farther, so nearer the horizon): 50 close starts, median
    # 61.36 s -> 60.95 s (zoom > 1 starts: 79.6 s -> 73.6 s). 0 disables it.
    pan_scan_deg: 90.0
    pan_scan_rate_deg_s: 30.0
    # not in the source: a slowed sweep (k > 1) tilts in steps instead of
    # smoothly: each stare_period_s it tilts at tilt_rate_deg_s for 1/k of
    # the period, then holds still. The same average speed and coverage,
    # but still frames without tilt blur: windy seed 39 (27 m away, zoom
    # 1.86, 1/125 s exposure, a 24 px pad smeared ~3.4 px) had the pad in
    # view in 166 smooth-sweep frames and decoded none (timeout); stepped,
    # it landed. 0: smooth sweeps.
    stare_period_s: 1.0
    # not in the source: after slow_after_turns turns of the sweeps without
    # the pad, they slow to at least slow_min_k (so they are stepped, above),
    # the spin too: windy seed 39 (27 m away at zoom 1, 1/125 s exposure) had
    # its 53 px pad smeared 7 px by the 30 deg/s tilt in all 485 frames it was
    # in view. The first turn keeps the full speed. 0 turns: never.
    slow_after_turns: 1.0
    slow_min_k: 1.5
    tilt_min_deg: -90.0
    tilt_max_deg: 0.0
    # not in the source: a search restarted after a loss first points the
    # camera (zoom and source as when last seen) at the pad's last bearing,
    # carried through the vehicle's yaw since; only then the sweeps
    last_bearing_first: true
  aim:
    camera_gain: 1.2
    camera_interval_s: 1.0
    aimed_deg: 3.0
    drone_yaw_gain: 1.0
    aligned_deg: 3.0
    tracking_gain: 5.0
    # not in the source: the gimbal pan is body-relative, so a P-only rate
    # loop lags a yawing vehicle by rate/gain (2 deg at 10 deg/s: outside a
    # zoomed 2 deg view). The pan rate also cancels the reported yaw rate.
    yaw_feedforward: true
  approach:
    forward_gain: 2.82         # 2 / cos 45 deg
    right_gain: 1.41
    close_deg: 3.0
    # not in the source (which approaches level): the approach's last
    # stretch is slow (forward ~ 2.82 sin(angle from the nadir), a time
    # constant of height / 2.82 m/s: 35 s at 100 m), so with the pad within
    # descend_within_deg of the nadir the vehicle descends at descent.up_m_s
    # (inside that cone over the pad) until the pad spans
    # descend_max_pad_deg (its image bounding box: the 1 m pad at 8 m, or
    # at 11 m turned 45 deg). 0 disables it.
    descend_within_deg: 10.0
    descend_max_pad_deg: 7.0
  align:
    yaw_gain: 1.0
    yaw_aligned_deg: 1.0
    yaw_hold_gain: 1.0
    horizontal_gain: 0.10
    horizontal_aligned_deg: 2.0
    # not in the source (one heading, 360): the concentric and IR pads are
    # square and land the same along any side, so turn at most 45 deg.
    # Set 360 for a pad whose direction matters (contacts, a wind sock, ...).
    heading_modulo_deg: 90.0
  descent:
    # source: 0.05. 0.10 measured better under gusts (windy seeds 1, 12, 16:
    # 0.216/0.184/0.298 m -> 0.200/0.159/0.228 m); nominal seed 16 unchanged
    horizontal_gain: 0.10
    up_m_s: -0.5
    # not in the source (one speed, 0.5 m/s): while the pad spans less than
    # fast_max_pad_deg (the 1 m pad from ~8 m up: the pad's angular size is
    # the altitude proxy, no altitude is read) the descent, and the
    # approach's descent over the pad, go at fast_up_m_s, as ArduPilot's own
    # LAND descends faster above LAND_ALT_LOW. Fixed-lens seed 3 (40 m away,
    # 25 m up) spent 52 s descending from 24 m at 0.5 m/s.
    fast_up_m_s: -1.0
    fast_max_pad_deg: 7.0
    realign_deg: 3.0
    commit_max_zoom: 2.0
    commit_min_pixel_size: 0.32
  recovery:
    detection_lost_s: 1.0
    detection_hold_s: 0.3
    # not in the source: far from the pad (aim camera, aim drone, approach) a
    # pad that decodes only in some frames still steers the vehicle: its last
    # bearing, carried forward by the yaw and gimbal motion since, for
    # memory_s; only then is it lost (zoom out 1). Transitions still need a
    # fresh detection (<= detection_hold_s), the remembered bearing neither
    # zooms nor descends, so after its last detection the vehicle moves at
    # most memory_s x the clamped horizontal speed (2 m/s forward, 1 m/s
    # right: 6.7 m) before it stops.
    # The looking-down modes keep detection_lost_s.
    memory_s: 3.0
    reacquire_window_s: 3.0
    zoom_out_max_s: 5.0
    # zoom out aims at this x the lens's zoom now on every control step
    # (20 Hz), so in practice the lens zooms out at its own top speed
    zoom_out_step_factor: 0.7
    ascent_up_m_s: 0.5
    ascent_max_s: 5.0
  zoom:
    min_pixel_size: 0.20
    max_pixel_size: 0.80
    target_pixel_size: 0.40
    # not in the source: looking straight down, the pad can be up to 3 deg
    # off the nadir (approach close_deg), outside a zoomed view at altitude.
    # In the looking-down modes the zoom is capped so the pad's nadir offset
    # is within look_down_fill of the half field of view; the cap is
    # enforced once the offset exceeds look_down_fill_max.
    look_down_fill: 0.5
    look_down_fill_max: 0.7
  clamps:
    forward_m_s: [-0.5, 2.0]
    right_m_s: [-1.0, 1.0]
    up_m_s: [-1.5, 1.0]        # Table 4: -0.5; -1.0 for the fast descent high above the pad, -1.5 for the
                               # unmarked site descent above 12 m (ArduPilot's WPNAV_SPEED_DN default)
    yaw_rate_deg_s: [-10.0, 10.0]
    max_speed_m_s: 2.0
    max_speed_ir_m_s: 1.0
    max_yaw_rate_deg_s: 30.0
    gimbal_rate_deg_s: 30.0
    gimbal_tilt_deg: [-90.0, 0.0]
    gimbal_pan_deg: [-90.0, 90.0]

detector:
  # whole-frame searches cycle through these apriltag quad_decimate values:
  # 1 finds pads down to ~24 px, 2 is ~3x faster; tracking windows use 1
  search_decimate: [1.0, 2.0]
  threads: 1
  # apriltag quad threshold: tiles with less local contrast (DN) are skipped;
  # 25 halves the time on noisy smooth ground and kept every detection we measured
  min_white_black_diff: 25
  max_hamming: 1
  min_decision_margin: 20.0
  roi_scale: 3.0      # tracking window: this many marker sizes around the last hit
  track_px: 100.0     # ... rescaled so the largest marker spans about this many pixels
  ir_equalize: true
