# ScanNet (colour resized to the 640x480 depth, depth in mm): real Kinect-like data.
# The loader itself brings the 1296x968 colour and labels to the depth size (K scaled).
data:
  dataset: scannet
tracking:
  iterations: 100  # supp. C.1
expansion:
  tau_unobs: 0.5  # real data (DESIGN §4)
mapping:
  iterations: 30  # supp. C.1
  lckm_window: 10
  scene_radius_depth_ratio: 3
