# Landing pads: a pad is a set of markers in one pad frame.
#   size_m: the tag's full printed width (all total_width cells).
#   offset_m: [forward, right] of the marker centre in the pad frame (m).
#   rotation_deg: marker up-axis from the pad's forward axis, clockwise.
#   spectrum: visual | ir;  inverted: black/white swapped in the image.
pads:
  # Source §3.7.2.3: AprilTag 48h12 concentric IDs 2, 1, 0, largest 1 m, on vinyl.
  # Each tagCustom48h12 has a 2x2-cell hole (1/5 of its width) where the next nests.
  visual-concentric:
    markers:
      - {family: tagCustom48h12, id: 2, size_m: 1.0,  spectrum: visual}
      - {family: tagCustom48h12, id: 1, size_m: 0.2,  spectrum: visual}
      - {family: tagCustom48h12, id: 0, size_m: 0.04, spectrum: visual}
  # Heated steel pad: tag36h11 ID 564, warm where the tag is white.
  ir-active:
    heated: true
    markers:
      - {family: tag36h11, id: 564, size_m: 0.8, spectrum: ir}
  # Unpowered aluminium pad: reflects the cold sky, so the tag appears inverted.
  ir-passive:
    markers:
      - {family: tag36h11, id: 564, size_m: 0.8, spectrum: ir, inverted: true}
  # A WhyCode marker (touchdownd.perception.whycode): family whycode6|7|8 (its bits), IDs from 1;
  # size_m is the printed sheet's width, the black disc's diameter with 15 % white margins each
  # side (the disc is size_m / 1.3).
  whycode-single:
    markers:
      - {family: whycode6, id: 3, size_m: 1.3, spectrum: visual}
  # A WhyCode bundle: four whycode6 markers (IDs 1-4) on 0.5 m sheets that meet in a 1 m square,
  # each disc 0.385 m; the pad's centre is where the four sheets meet.
  whycode-bundle:
    markers:
      - {family: whycode6, id: 1, size_m: 0.5, offset_m: [0.25, -0.25], spectrum: visual}
      - {family: whycode6, id: 2, size_m: 0.5, offset_m: [0.25, 0.25], spectrum: visual}
      - {family: whycode6, id: 3, size_m: 0.5, offset_m: [-0.25, 0.25], spectrum: visual}
      - {family: whycode6, id: 4, size_m: 0.5, offset_m: [-0.25, -0.25], spectrum: visual}
