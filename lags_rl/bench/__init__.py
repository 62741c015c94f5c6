"""Benchmarks of the hot paths: ``python -m lags_rl.bench [--quick] [--out FILE.json]``.

Each benchmark group returns records ``{"name", "map", "median_ms", "runs", ...}``; the command
prints them as a table and writes ``{"machine": ..., "<group>": [records]}`` as JSON. Groups
register themselves in :data:`BENCHMARKS`, so later parts of the stack add theirs (candidate
sampling, evaluation, training) without touching the runner.
"""

from .registry import BENCHMARKS, Record, benchmark, mid_exploration_world, time_ms
from .simulation import HOUSEEXPO, TimedSource, candidate_round, omega_zero_episode
from .training import PROFILE_SHARES, compare_backends, pointer_overrides, policy_and_batch_bytes, profile_shares

__all__ = ["BENCHMARKS", "HOUSEEXPO", "PROFILE_SHARES", "Record", "TimedSource", "benchmark", "candidate_round",
           "compare_backends", "mid_exploration_world", "omega_zero_episode", "pointer_overrides",
           "policy_and_batch_bytes", "profile_shares", "time_ms"]
