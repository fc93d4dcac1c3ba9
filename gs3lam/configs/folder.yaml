# Your own RGB-D data: a folder with camera.yaml, rgb/, depth/ (and optional poses, labels).
#   gs3lam-run --config folder data.root=/path/to/folder
# Real sensor data is assumed, so the TUM-like settings (DESIGN §4).
data:
  dataset: folder
tracking:
  iterations: 200
expansion:
  tau_unobs: 0.5
mapping:
  iterations: 150
  lckm_window: 20
  scene_radius_depth_ratio: 2
