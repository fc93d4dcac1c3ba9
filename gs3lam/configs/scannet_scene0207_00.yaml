inherit_from: scannet
data:
  root: data/scannet/scene0207_00
