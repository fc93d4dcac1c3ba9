inherit_from: scannet
data:
  root: data/scannet/scene0181_00
