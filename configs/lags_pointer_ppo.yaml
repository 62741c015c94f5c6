# The attention pointer of configs/lags_pointer_attention.yaml, fine-tuned by PPO: 40,000 more
# decisions from checkpoints/lags_pointer_attention.pt with torchrl's ClipPPOLoss (loss.algorithm=ppo:
# 4 passes over 4 minibatches of each 128-decision batch) instead of A2C, no teacher.
# python -m lags_rl.train --config configs/lags_pointer_ppo.yaml
# docs/methods/lags_pointer_teacher.md#a-ppo-fine-tune
maps: []  # no fixed maps: every episode on a generated one (docs/maps.md)
map_stream:
  share: 1.0
env:
  image_size: [95, 95]
  max_steps: 100
  candidate_source: lattice  # as good as the paper's BO candidates at 5 ms a decision (docs/candidates.md)
  reward: path
  path_weight: 0.05
  stop_failure_reward: -2.0
model:
  kind: candidate
  hidden: 128
  privileged_critic: true  # the critic also reads the true explored rate; the actor never does
  candidate_attention: 1  # each candidate is scored knowing the others (a greedy rule scores each alone)
  init_from: checkpoints/lags_pointer_attention.pt  # start from the shipped attention pointer
loss:
  gamma: 1.0
  algorithm: ppo  # the clipped surrogate, 4 epochs x 4 minibatches per batch (docs/training.md#the-loss)
optim:
  lr_end: 1.0e-5
  decay_power: 0.25
  total_frames: 40000
collector:
  workers: 1  # in-process and in step with the learner: reproducible bit for bit
  frames_per_batch: 128
logger:
  run_name: lags_pointer_ppo
  eval_every: 0
