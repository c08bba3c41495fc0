# A tiny run of the same programs, seconds long: for tests and CI. Same physics as forest.yaml.
run:
  seed: 0
sim:
  batch_size: 8
