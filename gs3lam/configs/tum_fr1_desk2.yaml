inherit_from: tum
data:
  root: data/TUM_RGBD/rgbd_dataset_freiburg1_desk2
tracking:
  iterations: 360  # fast hand-held motion (the authors use 360 on fr1)
