# A team trained as one: robots choose in turn within a team decision, share one reward (the team's
# progress minus its time and mean path), and learn with a centralised, privileged critic, starting
# from a single-robot pointer (python -m lags_rl.train --config configs/multi_robot_team.yaml
# model.init_from=checkpoints/lags_pointer_teacher.pt). docs/teams.md "A team trained as one".
# Only what differs from the defaults (--show-config prints them all).
maps: []  # no fixed maps: every episode on a generated one (docs/maps.md)
map_stream:
  share: 1.0
env:
  robots: 2  # the network does not depend on it: several sizes at once with collector.team_sizes=[2,4], a curriculum with --resume
  image_size: [95, 95]
  max_steps: 100
  candidate_source: lattice  # as good as BO at a few ms a decision (docs/candidates.md)
  reward: team  # one reward for every robot: progress to rho - path_weight (time + mean path) / 2R
  path_weight: 0.05
  stop_failure_reward: -2.0
model:
  kind: candidate
  hidden: 128
  privileged_critic: true  # the critic also reads the true explored rate (training only)
  centralised_critic: true  # one value for the team, from every robot's embedding
  turn_order: true  # no robot drives to within env.teammate_radius of a target chosen just before it
loss:
  gamma: 1.0
optim:
  lr_end: 1.0e-5
  decay_power: 0.25
  total_frames: 150000
collector:
  workers: 2
  frames_per_batch: 128
logger:
  run_name: multi_robot_team
  eval_every: 0
