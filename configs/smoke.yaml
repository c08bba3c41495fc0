# A tiny run of the same programs, seconds long: for tests and CI. Same physics as forest.yaml.
run:
  seed: 0
optics:
  subrays: 1
render:
  backend: embree
sim:
  batch_size: 16
bootstrap:
  episodes: 32
  force_episodes: 32
  duration: 0.05
  collection_size: 2
  calibration_samples: 64
  heldout_states: 8
  log_every: 2
  checkpoint_every: 2
