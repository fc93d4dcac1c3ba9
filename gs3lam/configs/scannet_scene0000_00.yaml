inherit_from: scannet
data:
  root: data/scannet/scene0000_00
