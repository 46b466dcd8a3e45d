# touchdownd default configuration. Keys of the included files may be
# overridden here, section by section.
include: [cameras.yaml, depth_cameras.yaml, pads.yaml, policy.yaml, daemon.yaml]
rig: h20t
pad: visual-concentric
