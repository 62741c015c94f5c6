# The candidate-pointer policy of configs/lags_pointer.yaml trained on the generated map stream
# instead of the seven fixed maps: every episode a fresh map (house, dungeon or cave, sides 40-160
# cells, the default map_stream.size_range: the paper's three sizes and 120x160 lie inside; docs/maps.md). python -m lags_rl.train --config configs/lags_pointer_stream.yaml
# Only what differs from the defaults (--show-config prints them all; candidates: frontier, the default).
maps: []  # no fixed maps: every episode on a generated one
map_stream:
  share: 1.0  # every training episode on a freshly generated map (each worker its own stream)
env:
  image_size: [95, 95]  # as the shipped pointer (its largest training map): larger maps are seen downsampled
  max_steps: 100
  reward: path
  path_weight: 0.05
  stop_failure_reward: -2.0
model:
  kind: candidate
  hidden: 128
loss:
  gamma: 1.0
optim:
  lr: 3.0e-4
  lr_end: 1.0e-5
  decay_power: 0.25
  total_frames: 300000
collector:
  workers: 1  # in-process and in step with the learner: reproducible bit for bit
  frames_per_batch: 128
logger:
  run_name: lags_pointer_stream
  eval_every: 0  # evaluate checkpoints with python -m lags_rl.evaluate --methods lags-pointer:checkpoint=...
