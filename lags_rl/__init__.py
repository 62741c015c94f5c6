"""LAGS: learned autonomous exploration with the shortest path (training, evaluation, baselines)."""

from .stopping import record_early_signals

record_early_signals()  # python -m lags_rl.train: a signal while torch is imported is a clean stop too
