"""Fit a stop classifier (:mod:`lags_rl.stop_classifier`) for a candidate-pointer checkpoint.

    python -m lags_rl.fit_stop --checkpoint checkpoints/lags_pointer_ppo.pt --episodes 800 \\
        --out checkpoints/lags_pointer_ppo_stop.pt

1. The checkpoint's policy drives ``--episodes`` episodes with its stop ignored, each on a fresh
   map of its config's map stream (``map_stream``, as in training), with one robot (or the team
   sizes of ``--robots`` in turn, started as in training: :func:`envs.task.team_starts`), the
   evaluation's sensor and cap. The maps come from a lane of the stream that no training run draws (one word,
   :data:`FIT_LANE`; a training worker's lane has two) and no evaluation set can equal
   (:func:`envs.map_stream.stream_seed`); with ``--maps``, a ``--map-share`` of the episodes is
   on one of those map files instead (drawn from the seed, e.g. real houses that no evaluation
   uses: ``python -m envs.maps houseexpo``). Before every decision it records the belief statistics
   (:class:`BeliefStats`) and, as the label, whether the true explored rate is past rho.
2. scikit-learn's ``MLPClassifier`` (two ReLU layers, early stopping) is fitted on the first
   ``1 - held_out`` of the episodes, on standardised statistics.
3. On the held-out episodes, for each threshold p, the stop at the first decision where the
   classifier gives at least p: the share of episodes that stop at or past rho, and the path at
   the stop over the path to rho (ratio of sums over those). The stored threshold is the smallest
   whose share is at least ``--reach`` (if none, the largest tried). The table is printed and
   stored in the file (``info``).

Same seed, same file. An existing ``--out`` is kept unless ``--force``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from envs.map_stream import MapStream, stream_seed
from envs.maps import GridMap, MapError, find_maps, load_map
from envs.task import MAX_ROBOTS, TaskConfig, team_starts

from .checkpoint import CheckpointError, config_of, load_checkpoint
from .episode import EpisodeSettings
from .methods.team_learned import TeamLearned
from .stop_classifier import STAT_NAMES, BeliefStats, StopClassifier
from .threads import single_threaded

FIT_LANE = (0x5709,)  # the stream lane of the fitting episodes: one word, no training worker's
THRESHOLDS = (0.3, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.98, 0.99, 0.995)


@dataclasses.dataclass
class FitEpisode:
    """One fitting episode: the statistics and true explored rate and path before every decision."""

    stats: np.ndarray  # (D, S)
    rates: np.ndarray  # (D,)
    paths: np.ndarray  # (D,)
    path_to_rho: float | None
    final_path: float


_LOADED: dict[str, TeamLearned] = {}  # per process: the checkpoint's method, loaded once


def episode_map(seed: int, index: int, stream: MapStream, maps: Sequence[str], share: float) -> GridMap:
    """The map of fitting episode ``index``: with probability ``share`` one of ``maps`` (uniform),
    else map ``index`` of the stream; the draw is a pure function of (seed, index)."""
    pick = np.random.default_rng(stream_seed(seed, FIT_LANE + (2,), index))
    if maps and pick.random() < share:
        return load_map(maps[int(pick.integers(len(maps)))])
    return stream.map_at(index)


def _episode(job: tuple[str, int, int, float, int, tuple[str, ...], float]) -> FitEpisode:
    """Episode ``index`` of the fitting, with ``robots`` robots (run in a worker process)."""
    checkpoint, seed, index, rho, robots, maps, share = job
    single_threaded()
    if checkpoint not in _LOADED:
        _LOADED[checkpoint] = TeamLearned(checkpoint=checkpoint, learned_stop=False)
        _LOADED[checkpoint].load()
    method = _LOADED[checkpoint]
    rows: list[tuple[np.ndarray, float, float]] = []

    def record():
        stats = BeliefStats()

        def test(world) -> bool:
            rows.append((stats(world), world.explored_rate, world.path_length))
            return False

        return test

    method.stop_rule = record
    stream = MapStream(dataclasses.replace(method._config.map_stream, share=1.0), seed=seed, lane=FIT_LANE)
    grid_map = episode_map(seed, index, stream, maps, share)
    rng = np.random.default_rng(stream_seed(seed, FIT_LANE + (1,), index))
    starts = team_starts(grid_map, robots, rng, TaskConfig.start_spread)  # one robot: random_start's cell
    result = method.run(grid_map, starts, EpisodeSettings(rho=rho), rng)
    stats, rates, paths = zip(*rows)
    return FitEpisode(np.stack(stats), np.array(rates), np.array(paths), result.path_length_to_95, result.path_length)


def collect(checkpoint: str, episodes: int, seed: int, workers: int, rho: float,
            robots: Sequence[int] = (1,), maps: Sequence[str] = (), map_share: float = 0.0) -> list[FitEpisode]:
    """The fitting episodes, in order (``workers`` processes); episode i has ``robots[i % len(robots)]``
    and its map from :func:`episode_map`."""
    jobs = [(checkpoint, seed, i, rho, int(robots[i % len(robots)]), tuple(maps), float(map_share))
            for i in range(episodes)]
    def report(done: Iterator[FitEpisode]) -> list[FitEpisode]:
        out = []
        for ep in done:
            out.append(ep)
            if len(out) % 100 == 0 or len(out) == len(jobs):
                print(f"  {len(out)} / {len(jobs)} episodes", flush=True)
        return out

    if workers <= 1:
        return report(map(_episode, jobs))
    with get_context("spawn").Pool(workers) as pool:
        return report(pool.imap(_episode, jobs, chunksize=4))


def stop_table(probabilities: list[np.ndarray], episodes: list[FitEpisode], rho: float,
               thresholds: Sequence[float] = THRESHOLDS) -> list[dict[str, float]]:
    """For each threshold: the share of ``episodes`` whose first decision with a probability of at
    least it is at or past rho (an episode that never stops ends where it ended, past rho), and
    the path there over the path to rho, a ratio of sums over those."""
    table = []
    for t in thresholds:
        reached, at_stop, to_rho = 0, 0.0, 0.0
        for p, ep in zip(probabilities, episodes):
            hits = np.flatnonzero(p >= t)
            rate, path = (ep.rates[hits[0]], ep.paths[hits[0]]) if len(hits) else (1.0, ep.final_path)
            if rate >= rho and ep.path_to_rho is not None:
                reached += 1
                at_stop += path
                to_rho += ep.path_to_rho
        table.append({"threshold": float(t), "reached": reached / len(episodes),
                      "path_at_stop_over_path_to_rho": float(at_stop / to_rho) if to_rho else float("nan")})
    return table


def fit(episodes: list[FitEpisode], rho: float, held_out: float, reach: float, seed: int,
        info: dict[str, Any]) -> tuple[StopClassifier, list[dict[str, float]]]:
    """Fit on the first episodes, choose the threshold on the held-out ones."""
    from sklearn.neural_network import MLPClassifier
    from sklearn.preprocessing import StandardScaler

    n_fit = int(round(len(episodes) * (1.0 - held_out)))
    if not 1 <= n_fit < len(episodes):
        raise ValueError(f"held_out={held_out} leaves {n_fit} of {len(episodes)} episodes to fit on; "
                         f"both parts need at least one")
    train, test = episodes[:n_fit], episodes[n_fit:]
    x = np.concatenate([ep.stats for ep in train])
    y = np.concatenate([ep.rates >= rho for ep in train])
    if y.all() or not y.any():
        raise ValueError(f"every fitting decision has the same label (past rho: {bool(y[0])}); run more episodes")
    scaler = StandardScaler().fit(x)
    mlp = MLPClassifier((64, 64), max_iter=400, early_stopping=True, random_state=seed).fit(scaler.transform(x), y)
    classifier = StopClassifier.from_sklearn(scaler, mlp, threshold=1.0)
    table = stop_table([classifier.probability(ep.stats) for ep in test], test, rho)
    good = [row["threshold"] for row in table if row["reached"] >= reach]
    classifier.threshold = min(good) if good else max(row["threshold"] for row in table)
    classifier.info = dict(info, fit_episodes=len(train), held_out_episodes=len(test), fit_decisions=len(y),
                           reach=reach, table=table)
    return classifier, table


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m lags_rl.fit_stop", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="a model.kind=candidate checkpoint (the policy that drives)")
    p.add_argument("--out", required=True, help="the stop classifier file to write")
    p.add_argument("--episodes", type=int, default=800, help="fitting episodes, each on a fresh stream map (default 800)")
    p.add_argument("--held-out", type=float, default=0.2, help="share of the episodes that choose the threshold (default 0.2)")
    p.add_argument("--reach", type=float, default=0.97,
                   help="the threshold is the smallest whose held-out episodes stop past rho this often (default 0.97)")
    p.add_argument("--rho", type=float, default=EpisodeSettings.rho, help="the explored rate to stop past (default 0.95)")
    p.add_argument("--robots", default="1", help="robots per episode, a comma list taken in turn (default 1; "
                   "the path is the team's, the distances robot 0's)")
    p.add_argument("--maps", nargs="*", default=[], help="map files or folders: a --map-share of the episodes on "
                   "one of them (e.g. real houses no evaluation uses), the rest on the stream")
    p.add_argument("--map-share", type=float, default=None,
                   help="share of the episodes on --maps (default 0.5 with --maps)")
    p.add_argument("--seed", type=int, default=0, help="the stream's seed and the fit's (default 0)")
    p.add_argument("--workers", type=int, default=2, help="processes driving episodes (default 2)")
    p.add_argument("--force", action="store_true", help="replace an existing --out")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.episodes < 2 or args.workers < 1 or not 0 < args.held_out < 1 or not 0 < args.reach <= 1 \
                or not 0 < args.rho < 1 or args.seed < 0:
            raise ValueError("need --episodes >= 2, --workers >= 1, 0 < --held-out < 1, 0 < --reach <= 1, "
                             "0 < --rho < 1 and --seed >= 0")
        try:
            robots = [int(v) for v in args.robots.split(",")]
        except ValueError:
            robots = []
        if not robots or not all(1 <= n <= MAX_ROBOTS for n in robots):
            raise ValueError(f"--robots: expected a comma list of robot counts 1-{MAX_ROBOTS}, got {args.robots!r}")
        share = (0.5 if args.maps else 0.0) if args.map_share is None else args.map_share
        if args.map_share is not None and not (args.maps and 0 <= share <= 1):
            raise ValueError(f"--map-share needs --maps and a share in [0, 1], got {args.map_share}")
        try:
            maps = [str(p) for p in find_maps(args.maps)] if args.maps else []
        except MapError as exc:
            raise ValueError(f"--maps: {exc}") from None
        out = Path(args.out)
        if out.exists() and not args.force:
            raise ValueError(f"{out}: exists; pass --force to replace it")
        config = config_of(load_checkpoint(args.checkpoint))
        if config.model.kind != "candidate":
            raise CheckpointError(f"{args.checkpoint}: a stop classifier needs a model.kind=candidate checkpoint, "
                                  f"this one is model.kind={config.model.kind}")
    except (ValueError, CheckpointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    on_maps = f" and, {share:g} of them, {len(maps)} map files" if maps else ""
    print(f"driving {args.episodes} episodes of {args.checkpoint} (stop ignored) on map stream lane {FIT_LANE}{on_maps}, "
          f"seed {args.seed}, robots {robots}, {args.workers} worker(s)", flush=True)
    try:
        episodes = collect(args.checkpoint, args.episodes, args.seed, args.workers, args.rho, robots, maps, share)
    except KeyboardInterrupt:
        print(f"stopped by SIGINT while driving the episodes: {out} was not written", file=sys.stderr)
        return 130
    info = {"checkpoint": str(args.checkpoint), "seed": args.seed, "rho": args.rho, "lane": list(FIT_LANE), "robots": robots,
            "maps": maps, "map_share": share, "episodes": args.episodes, "stats": list(STAT_NAMES)}
    try:
        classifier, table = fit(episodes, args.rho, args.held_out, args.reach, args.seed, info)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"held-out episodes ({classifier.info['held_out_episodes']}): threshold, share stopping past rho, "
          f"path at the stop / path to rho")
    for row in table:
        mark = "  <- stored" if row["threshold"] == classifier.threshold else ""
        print(f"  {row['threshold']:.3f}  {row['reached']:.3f}  {row['path_at_stop_over_path_to_rho']:.3f}{mark}")
    classifier.save(out)
    print(f"wrote {out} (threshold {classifier.threshold})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
