# GS baseline (Niroui et al.): frontier candidates, global score only, the same trainer as LAGS.
# Only what differs from the defaults (python -m lags_rl.train --show-config prints them all).
env:
  image_size: [96, 96]
scoring:
  use_local: false
logger:
  run_name: gs
