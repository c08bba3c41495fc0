# A tiny run of the same programs, seconds long: for tests and CI.
run:
  seed: 0
dynamics:
  dt: 0.02
