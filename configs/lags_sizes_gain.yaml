# LAGS beyond the paper: trained on mixed map sizes (the paper's three 60x80 maps plus 2 x 77x93 and
# 2 x 95x95 of maps/train_sizes, three workers sharing them) with the candidates' MI gain drawn in the
# image (env.candidate_plane: gain). Everything else as configs/lags.yaml (paper Table 2).
# LAGS (Feng et al. 2023): BO candidates, local + global scoring, A3C-style training.
# Table 2 values: 3 workers (one per training map), T = 30, lr 1e-4 with polynomial decay,
# Adam, alpha = 0.5, beta = 0.01, gamma = 0.99, rho = 0.95, eta = 0.75, nu = 2.5, kappa = 5.
env:
  maps: [maps/train, maps/train_sizes]
  image_size: [96, 96]
  max_steps: 60
  sensor_radius: 20.0
  sensor_beams: 720
  rho: 0.95
  path_weight: 0.1
  candidate_plane: gain
sampler:
  source: bo
  options: {}
  max_candidates: 25
model:
  hidden: 256
  eta: 0.75
  use_local: true
  gain_high: 0.7
  gain_low: 0.02
  min_clearance: 1
loss:
  gamma: 0.99
  lmbda: 0.95
  critic_coeff: 0.5
  entropy_coeff: 0.01
  max_grad_norm: 40.0
optim:
  lr: 1.0e-4
  lr_end: 1.0e-6
  decay_power: 1.0
  total_frames: 200000
collector:
  frames_per_batch: 30
  workers: 3
  device: cpu
logger:
  run_name: lags_sizes_gain
  log_dir: runs
  eval_every: 200
  eval_maps: [maps/test]
  eval_episodes: 2
  image_every: 100
  checkpoint_every: 100
seed: 0
time_limit_minutes: null
