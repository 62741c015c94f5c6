# LAGS (Feng et al. 2023): BO candidates, local + global scoring, A3C-style training.
# Only what differs from the defaults (python -m lags_rl.train --show-config prints them all); the
# defaults are the paper's Table 2: T = 30, lr 1e-4 with polynomial decay, Adam, alpha = 0.5,
# beta = 0.01, gamma = 0.99, rho = 0.95, eta = 0.75; one worker per training map (3, maps/train).
env:
  candidate_source: bo  # GPR/BO candidates (paper section 4): nu = 2.5, kappa = 5
  image_size: [96, 96]  # the network's image: smaller maps are padded, larger ones downsampled to fit
