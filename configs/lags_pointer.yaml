# The candidate-pointer policy: one robot, the network scores every candidate and stop
# itself, trained on the metric (python -m lags_rl.train --config configs/lags_pointer.yaml).
# Only what differs from the defaults (--show-config prints them all; candidates: frontier, the default).
maps: [maps/train, maps/train_sizes]  # 60x80, 77x93 and 95x95: one network for every size (adaptive pooling)
env:
  max_steps: 100  # decisions before truncation (the largest training maps need about 40)
  reward: path  # the metric: -path cost per decision, progress to rho 95 % as a potential, a stop pays only past rho
  path_weight: 0.05  # per sensor radius driven; 25 radii (a long 95x95 episode) cost 1.25
  stop_failure_reward: -2.0  # a stop below rho: worse than any path a policy could save by stopping
model:
  kind: candidate  # picks a candidate slot (or stop) through a masked categorical
  hidden: 128  # image embedding size (no LSTM in this policy)
loss:
  gamma: 1.0  # the metric is undiscounted; so the progress shaping leaves the best policy unchanged
optim:
  lr: 3.0e-4  # larger batches than the paper's 30 steps allow a larger step
  lr_end: 1.0e-5
  decay_power: 0.25  # the rate stays high for most of the run ((1 - p)^0.25: 84 % at half-way)
  total_frames: 300000
collector:
  workers: 1  # in-process and in step with the learner: reproducible bit for bit
  frames_per_batch: 128  # decisions per update (several episodes)
logger:
  run_name: lags_pointer
  eval_every: 0  # off here (logger.eval_every=N: every N updates, pointer against nf, eval/ curves)
