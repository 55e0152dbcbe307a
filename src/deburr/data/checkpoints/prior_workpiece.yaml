# Training configuration of the shipped prior (see README.md beside it).
model:
  n_holes: 5          # a hole-id conditioning token beside x0 and the target pose
train:
  steps: 20000
  threads: 1          # the result is deterministic given the seed and the thread count
