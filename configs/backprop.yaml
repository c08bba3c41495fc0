# The backprop comparison, policy recipe, at the paper's scale: the forest world, the 1,398-ommatidia
# Drosophila eye, 40,000 episodes (bootstrap.episodes + bootstrap.force_episodes, as many as the Hebbian
# main job flies), each a state near the goal coasting for T = 0.2 s, learning at K = 1. The student
# (the same TensorController, A and B as nn.Parameters) regresses a true-state PD teacher with Adam.
# hebbvision-train --config configs/backprop.yaml --out runs/backprop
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
  subrays: 1
backprop:
  recipe: policy
  optimizer: adam
  lr_schedule: cosine
  steps_per_batch: 32
  minibatch: 512
  weight_decay: 1.0e-2
  rot_range_deg: 10.0
  trans_range: 0.2
  omega_std: 0.5
  v_std: 0.1
  settle_steps: 5
