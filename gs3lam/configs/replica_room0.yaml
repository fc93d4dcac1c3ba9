inherit_from: replica
data:
  root: data/Replica/room0
