inherit_from: scannet
data:
  root: data/scannet/scene0059_00
