inherit_from: tum
data:
  root: data/TUM_RGBD/rgbd_dataset_freiburg2_xyz
