inherit_from: 7scenes
data:
  root: data/7scenes/redkitchen/seq-01  # the folder holding frame-XXXXXX.* files
