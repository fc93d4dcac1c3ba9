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
  # 20x the paper's 0.01. Nearly all semantic errors lie within 1 px of a class boundary
  # (office0-synth frames 0-199: 98.6 % of them), where the colour of these mesh renders shows
  # no edge: a larger weight lets the geometry follow the label boundaries. mIoU 95.1 % at
  # 0.01, 96.2 % at 0.05, 97.1 % at 0.2, with ATE 0.47 / 0.48 / 0.45 cm and PSNR 40.1 /
  # 40.0 / 40.3 dB (one H100 run each; lr_feature 0.05 or lr_decoder 2e-3 changed little).
  weight_semantic: 0.2
  lckm_window: 24  # only used with keyframe_strategy: lckm
  scene_radius_depth_ratio: 3
