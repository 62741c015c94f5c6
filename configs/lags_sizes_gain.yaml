# LAGS beyond the paper: trained on mixed map sizes (the paper's three 60x80 maps plus 2 x 77x93 and
# 2 x 95x95 of maps/train_sizes, three workers sharing them) with the candidates' MI gain drawn in the
# image (env.candidate_plane: gain). Everything else as configs/lags.yaml (paper Table 2).
maps: [maps/train, maps/train_sizes]
env:
  candidate_source: bo
  image_size: [96, 96]
  candidate_plane: gain
collector:
  workers: 3
logger:
  run_name: lags_sizes_gain
