# Microsoft 7-Scenes (640x480 Kinect v1, depth in mm, 0 = invalid): TUM-like real data.
data:
  dataset: 7scenes
tracking:
  iterations: 200
expansion:
  tau_unobs: 0.5
mapping:
  iterations: 150
  lckm_window: 20
  scene_radius_depth_ratio: 2
