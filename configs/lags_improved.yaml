# The paper's LAGS (its action, network, candidates and reward: configs/lags.yaml) with an improved
# training setup: synchronous workers, a larger step, masked omega, a lower initial stop rate.
# Only what differs from the defaults (--show-config prints them all).
# Advantages: loss.normalize_advantage stays "batch" (the default), which with collector.sync means
# one standardisation over the combined [3 workers, 30 steps] batch (90 decisions, 3 episodes'
# worth) instead of over each worker's 30; loss.normalize_advantage=none is the alternative.
env:
  candidate_source: bo  # GPR/BO candidates (section 4), as configs/lags.yaml
  image_size: [96, 96]
model:
  stop_bias: -5.0  # a fresh policy stops within 30 decisions with p = 0.18 (the default -3: 0.76)
loss:
  mask_omega: true  # omega's log-prob only where omega could change the candidate (not on stops)
optim:
  lr: 2.0e-4  # one update per 90 decisions: 3x fewer, larger steps than 1e-4 per 30
  lr_end: 1.0e-5
  decay_power: 0.25  # stays up: 85 % of lr at half-way, 58 % at 90 % of the run, 81 % on average (the default 1: linear)
collector:
  sync: true  # the 3 workers (one per training map) collect in step: one [3, 30] on-policy update
logger:
  run_name: lags_improved
