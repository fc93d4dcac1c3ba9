# ScanNet (colour resized to the 640x480 depth, depth in mm): real Kinect-like data.
data:
  dataset: scannet
  resize: [640, 480]
tracking:
  iterations: 100  # supp. C.1
expansion:
  tau_unobs: 0.5  # real data (DESIGN §4)
mapping:
  iterations: 30  # supp. C.1
  lckm_window: 10
  scene_radius_depth_ratio: 3
