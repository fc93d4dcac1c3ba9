"""Reading and writing run outputs: TUM trajectories, PLY maps, checkpoints."""
