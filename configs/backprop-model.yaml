# The backprop comparison, forward-model recipe, at the paper's scale: exactly the Hebbian main job's
# episodes (configs/forest.yaml: 20,000 torque episodes in the forest, 20,000 force episodes in 64 random
# worlds, T = 0.2 s, K = 1); Adam fits y_dot ~ W (command x (y - ybar)) and A, B are formed from W as
# Algorithm 1 forms them from M P^-1 (index swap, efference-copy calibration).
# hebbvision-train --config configs/backprop-model.yaml --out runs/backprop-model
run:
  seed: 0
  device: cpu
  dtype: float32
eye:
  name: buchner71
optics:
  subrays: 7
  filter: lognormal
  quantize: true
world:
  name: forest
  seed: 0
render:
  backend: embree-mp
sim:
  batch_size: 256
control:
  k_p: 1.0
  k_d: 0.5
bootstrap:
  method: backprop
  episodes: 20000
  force_episodes: 20000
  duration: 0.2
  force_worlds: collection
  subrays: 1
  centered: true
backprop:
  recipe: model
  optimizer: adam
  lr_schedule: cosine
  steps_per_batch: 32
  minibatch: 512
  weight_decay: 1.0e-2
