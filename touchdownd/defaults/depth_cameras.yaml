# Stereo depth cameras of the geometric site check (SPEC.md §4.1). Each names
# its imager in `cameras` (kind: depth: the rectified image of one of the
# pair, the depth image's intrinsics); FOV = 2 atan(sensor / (2 f)).
cameras:
  # Intel RealSense D455 depth imager at 1280x720 (Intel RealSense D400 series
  # product family datasheet, D455: OV9782 sensors, 3 um pixels; depth FOV
  # 87 x 58 deg at 1280x800, so 87 x 56 deg at 720 rows). f = 3.84 mm /
  # (2 tan 43.5 deg).
  d455-depth:
    kind: depth
    sensor_width_mm: 3.84
    sensor_height_mm: 2.16
    focal_length_mm: 2.023
    resolution: [1280, 720]
    processing_resolution: [640, 360]
  # The DJI Matrice 350 RTK's downward vision pair as the Payload SDK hands it
  # out (dji_perception.h: rectified 8-bit grey images per direction, 640x480,
  # with intrinsics and the pair's rotation/translation from
  # DjiPerception_GetStereoCameraParameters). The pair is stacked vertically
  # and the images are delivered upright (480 wide, 640 tall): the source
  # (§4.5.1) turned the cameras so the skids block less of the view. The FOV
  # here (about 90 x 106 deg) follows DJI's published downward vision FOV;
  # the aircraft's own calibration replaces it at run time.
  m350-down:
    kind: depth
    sensor_width_mm: 1.44
    sensor_height_mm: 1.92
    focal_length_mm: 0.72
    resolution: [480, 640]
    processing_resolution: [480, 640]

stereo_cameras:
  d455:
    imager: d455-depth
    baseline_m: 0.095          # Intel datasheet
    arrangement: horizontal
    depth_range_m: [0.6, 20.0] # 0.6 m: the datasheet's ideal near range at 1280x720
    rate_hz: 30
    attitude: imu              # the D455's own BMI055 accelerometer + gyroscope, EMA-fused
    source: "Intel RealSense D400 series datasheet (D455); SPEC.md §4.1"
  m350-down:
    imager: m350-down
    # NOT a measured figure: an assumed nominal baseline, replaced at run time
    # by the translation DjiPerception_GetStereoCameraParameters reports
    baseline_m: 0.10
    arrangement: vertical
    depth_range_m: [0.6, 30.0]
    rate_hz: 20
    attitude: vehicle          # the drone's fused attitude topic (camera fixed to the frame)
    # ASSUMED: the upright images' top edge toward the nose; check it on the
    # aircraft (tilt the nose down: the ground should move toward the image top)
    mount_yaw_deg: 0.0
    source: "DJI Payload SDK dji_perception.h (640x480 rectified pairs); baseline assumed, see above"
