# TUM RGB-D (640x480, depth scale 5000): real Kinect data with motion blur and depth holes,
# hence more tracking steps than the synthetic benchmarks (DESIGN §4: 200-360).
data:
  dataset: tum
tracking:
  iterations: 200
expansion:
  tau_unobs: 0.5
mapping:
  iterations: 150
  lckm_window: 20
  scene_radius_depth_ratio: 2
