# The paper's setting (default config of the main job): forest world, the 1,398-ommatidia
# Drosophila eye, 20,000 learning episodes. Units: SI, fly-like scale (see README).
run:
  seed: 0
  device: cpu
  dtype: float32
dynamics:
  order: second
  dt: 0.01
  mass: 1.0e-6
  inertia: [4.0e-13, 4.0e-13, 4.0e-13]
  damping_rot: 4.0e-13
  damping_trans: 1.0e-6
