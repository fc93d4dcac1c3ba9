# Replica (NICE-SLAM renders, 1200x680, depth scale 6553.5): the paper's main benchmark.
# Per-scene files set data.root; or: gs3lam-run --config replica data.root=/path/to/office0
data:
  dataset: replica
tracking:
  iterations: 40  # supp. C.1
expansion:
  tau_unobs: 0.1  # synthetic data with exact depth (DESIGN §4)
mapping:
  iterations: 60  # supp. C.1
  # 10x the paper's 2.5e-3. Adam moves a feature by about lr per step whatever the loss
  # weight, and a Gaussian added late sees few steps: on office0-synth frames 0-199 mIoU
  # went from 93.5 % to 95.3 % (ATE and PSNR unchanged within run-to-run noise).
  lr_feature: 0.025
  lckm_window: 24  # only used with keyframe_strategy: lckm
  scene_radius_depth_ratio: 3
