# Shared-parameter multi-robot training: two robots on one map, one
# candidate-pointer network for both (python -m lags_rl.train --config configs/multi_robot.yaml).
# Only what differs from the defaults (--show-config prints them all; candidates: frontier, the default).
# A frame is one team decision.
maps: [maps/train, maps/train_sizes]  # the paper's 60x80 maps and the 77x93 / 95x95 ones: the policy sees every size
env:
  robots: 2  # two robots share the map and its belief (envs.multi_robot through PettingZooWrapper)
model:
  kind: candidate  # the shared-parameter policy that picks a candidate (stop, continue) per robot
  hidden: 128  # image embedding size (no LSTM in this policy)
collector:
  workers: 2  # two asynchronous workers sharing the seven training maps
logger:
  run_name: multi_robot
  eval_every: 0  # off here (logger.eval_every=20: pointer against nf with env.robots robots, eval/ curves)
