inherit_from: tum
data:
  root: data/TUM_RGBD/rgbd_dataset_freiburg3_long_office_household
