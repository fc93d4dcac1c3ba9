inherit_from: replica
data:
  root: data/Replica/office2
