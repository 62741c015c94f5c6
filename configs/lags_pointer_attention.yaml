# The teacher-trained candidate pointer of configs/lags_pointer_teacher.yaml whose candidates attend
# to each other before they are scored (model.candidate_attention, one transformer encoder layer):
# python -m lags_rl.train --config configs/lags_pointer_attention.yaml
# The teacher is lags-fixed:omega=0 on the same candidates, stopping once the true explored rate
# passes rho (lags_rl.teacher; training only). DAgger for the first teacher.imitation_frames: the
# student drives, the teacher labels every state it reaches, the actor learns the labels; then the
# A2C loss with entropy plus a cloning term that decays to zero. docs/methods/lags_pointer_teacher.md#candidates-that-see-each-other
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
loss:
  gamma: 1.0
optim:
  lr: 3.0e-4
  lr_end: 1.0e-5
  decay_power: 0.25
  total_frames: 150000
teacher:
  rule: lags-fixed
  imitation_frames: 30000  # DAgger: 20 % of the run
  clone_decay_frames: 60000  # then the cloning term (teacher.clone_coef 1 at first) fades out over 40 % of the run
collector:
  workers: 1  # in-process and in step with the learner: reproducible bit for bit
  frames_per_batch: 128
logger:
  run_name: lags_pointer_attention
  eval_every: 0
