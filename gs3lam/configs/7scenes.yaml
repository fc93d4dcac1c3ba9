# Microsoft 7-Scenes (640x480 Kinect v1, depth in mm, 0 = invalid): TUM-like real data.
data:
  dataset: 7scenes
  # Colour is not registered to depth: camera-intrinsics.txt (585) is the depth camera's, and
  # the colour camera has the usual Kinect v1 colour focal length. Resampling colour into the
  # depth camera cut the photometric disagreement between frames 0-45 and their neighbours
  # 5 apart (ground-truth poses) from 0.0257 to 0.0192 mean absolute error; redkitchen frames
  # 0-49 at 320x240 on a CPU: ATE 0.357 cm (unregistered: 0.472), depth L1 1.11 cm (1.42),
  # PSNR 34.0 dB (30.3; against the registered colour). Frames 0-149, where the images blur:
  # ATE 1.84 cm (1.99), PSNR 26.4 dB (24.1), though frames 0-99 alone drift more (1.23 cm
  # against 0.88). At 640x480 on one H100, frames 0-49: ATE 0.367-0.371 cm in three runs
  # (0.46), PSNR 31.2 dB, depth L1 1.13 cm, 0.62 s per frame; frames 0-299: 3.86 cm (2.41).
  color_intrinsics: [525, 525, 320, 240]
tracking:
  iterations: 200
  # Stop a frame's tracking once its best loss fell by < 0.5 % over 20 steps. Redkitchen
  # frames 0-49 at 320x240 on a CPU: 61.6 of 200 steps per frame, ATE 0.467 cm (all 200:
  # 0.463), PSNR 29.75 dB (29.72), 11.6 s per frame (17.3). Set 0 for the paper's fixed count.
  stop_tolerance: 0.005
expansion:
  tau_unobs: 0.5
mapping:
  # LCKM and half the paper's 150 steps: redkitchen frames 0-49 at 320x240 on a CPU,
  # PSNR 30.27 dB (RSKM with 150 steps: 29.75), ATE 0.472 cm (0.467), depth L1 1.42 cm
  # (1.46), 7.6 s per frame (11.6). LCKM with 150 steps: 30.25 dB, 0.466 cm, 13.6 s.
  # At 640x480 on one H100 (shared by five runs): 28.43 dB (28.11), 0.466 cm (0.470),
  # 1.64 s per frame (2.23).
  # The camera sweeps through the kitchen, so the keyframes that share its view are the
  # ones worth refining; the paper's RSKM comparison is on Replica. Past frame ~60 the
  # images blur and the track drifts with either strategy (frames 0-299: 2.47 cm).
  iterations: 75
  keyframe_strategy: lckm
  lckm_window: 20
  scene_radius_depth_ratio: 2
