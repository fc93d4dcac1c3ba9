inherit_from: scannet
data:
  root: data/scannet/scene0106_00
