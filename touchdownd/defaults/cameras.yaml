# Camera models. FOV = 2 atan(sensor / (2 f)), f = zoom * focal_length_mm.
# resolution: the stream as delivered, and the size the detector decodes at;
# processing_resolution: the size its whole-frame quad search is decimated to
# (the source method resized 1920x1440 to 800x600 on a Raspberry Pi 4 and
# detected there; touchdownd decodes the bits at full resolution).
cameras:
  # DJI Zenmuse H20T (source dissertation; optics read from the author's flight code)
  h20t-wide:
    kind: wide
    sensor_width_mm: 6.29
    sensor_height_mm: 4.71
    focal_length_mm: 4.50
    resolution: [1920, 1440]
    processing_resolution: [800, 600]
  h20t-zoom:
    kind: zoom
    sensor_width_mm: 7.41
    sensor_height_mm: 5.56
    focal_length_mm: 6.83
    zoom_min: 1.0
    zoom_max: 17.56        # 119.94 mm / 6.83 mm
    zoom_rate_per_s: 2.0   # lens speed: zoom factor changes by at most x2 per second
    resolution: [1920, 1440]
    processing_resolution: [800, 600]
  h20t-ir:
    kind: ir
    sensor_width_mm: 7.68
    sensor_height_mm: 6.144
    focal_length_mm: 13.5
    resolution: [640, 512]
    processing_resolution: [640, 512]
  # A generic fixed-lens 1080p MAVLink gimbal camera (1/2.3-inch sensor, 4.4 mm
  # lens: about 70 deg horizontal FOV). Example values: measure your own camera.
  generic-1080p:
    kind: wide
    sensor_width_mm: 6.17
    sensor_height_mm: 3.47
    focal_length_mm: 4.4
    resolution: [1920, 1080]
    processing_resolution: [960, 540]
  # Fixed-lens 1080p gimbal cameras (no zoom) as most ArduPilot/PX4 vehicles
  # carry: a 1/2.3-inch 16:9 sensor behind a 62 deg and an 81 deg (horizontal)
  # lens. f = 6.17 mm / (2 tan(FOV / 2)). Example values: measure your own camera.
  fixed-62-1080p:
    kind: wide
    sensor_width_mm: 6.17
    sensor_height_mm: 3.47
    focal_length_mm: 5.134
    resolution: [1920, 1080]
    processing_resolution: [960, 540]
  fixed-81-1080p:
    kind: wide
    sensor_width_mm: 6.17
    sensor_height_mm: 3.47
    focal_length_mm: 3.615
    resolution: [1920, 1080]
    processing_resolution: [960, 540]

rigs:
  h20t:
    cameras: [h20t-wide, h20t-zoom, h20t-ir]
    wide: h20t-wide
    zoom: h20t-zoom
    ir: h20t-ir
  generic-1080p:
    cameras: [generic-1080p]
    wide: generic-1080p
  fixed-62-1080p:
    cameras: [fixed-62-1080p]
    wide: fixed-62-1080p
  fixed-81-1080p:
    cameras: [fixed-81-1080p]
    wide: fixed-81-1080p
