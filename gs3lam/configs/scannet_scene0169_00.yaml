inherit_from: scannet
data:
  root: data/scannet/scene0169_00
