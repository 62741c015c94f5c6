"""Figures: ``python -m lags_rl.plots candidates --map PNG [--seed S] [--rate R] --out fig3.png``.

``candidates`` draws paper Fig. 3 for one map state: (a) the belief with the robot and its
local window, (b) the exact MI surface, (c) the GP mean after the Sobol samples, (d) after the
BO iterations, (e) the local round, (f) the chosen global (red) and local (blue) candidates.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from envs import BeamSensor, ExplorationWorld, GridMap, MapError, load_map  # noqa: E402
from envs.candidates import BOSource, mi_surface  # noqa: E402
from envs.candidates.dense import surface_image  # noqa: E402
from lags_rl.methods.nf import explore_until  # noqa: E402

BELIEF_COLOURS = np.array([[1.0, 1.0, 1.0], [0.15, 0.15, 0.15], [0.62, 0.62, 0.62]])  # free, occupied, unknown


def belief_rgb(world: ExplorationWorld) -> np.ndarray:
    """(H, W, 3) picture of the belief: free white, occupied dark, unknown grey."""
    return BELIEF_COLOURS[world.belief.array.astype(np.int64)]  # -1 (unknown) takes the last row


def save_figure_atomic(fig, path: Path, dpi: int = 120) -> None:
    """Save a matplotlib figure through a temporary file in the same folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def candidates_figure(world: ExplorationWorld, source: BOSource, seed: int):
    """Paper Fig. 3 for the world's current state; returns the matplotlib figure."""
    run = source.run(world, np.random.default_rng(seed))
    cells, exact = mi_surface(world, source.min_clearance)
    vmax = max(float(exact.max()) if len(exact) else 1.0, 1.0)
    window = source.local_window if source.local_window is not None else world.sensor.radius
    r, c = world.position
    fig, axes = plt.subplots(2, 3, figsize=(13, 8.5))
    panels = [
        ("(a) belief, robot, local window", None, None),
        ("(b) exact MI surface", surface_image(world, cells, exact), None),
        (f"(c) GP mean, {len(run.initial)} Sobol samples", surface_image(world, run.domain, run.mean_initial), run.initial),
        (f"(d) GP mean after {len(run.bo)} BO iterations", surface_image(world, run.domain, run.mean_global), run.bo),
        (f"(e) local round, {len(run.local)} samples", surface_image(world, run.domain[run.local_domain], run.mean_local),
         run.local),
        ("(f) candidates: global red, local blue", None, None),
    ]
    for ax, (title, image, samples) in zip(axes.ravel(), panels):
        ax.imshow(belief_rgb(world), interpolation="nearest")
        if image is not None:
            shown = ax.imshow(np.clip(image, 0, None), cmap="viridis", vmin=0, vmax=vmax, interpolation="nearest")
        if samples is not None and len(samples):
            ax.scatter(samples[:, 1], samples[:, 0], s=9, c="white", edgecolors="black", linewidths=0.4)
        ax.plot(c, r, marker="o", color="magenta", markersize=6)
        ax.set_title(title, fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0, 0].add_patch(plt.Circle((c, r), window, fill=False, color="tab:blue", linestyle="--"))
    h, w = world.map.shape
    for ax in axes.ravel():  # keep every panel on the map's extent (the window may stick out)
        ax.set_xlim(-0.5, w - 0.5)
        ax.set_ylim(h - 0.5, -0.5)
    cand = run.candidates
    for is_local, colour in ((False, "red"), (True, "blue")):
        pts = cand.points[cand.is_local == is_local]
        axes[1, 2].scatter(pts[:, 1], pts[:, 0], s=28, c=colour, edgecolors="white", linewidths=0.6)
    fig.colorbar(shown, ax=axes.ravel().tolist(), shrink=0.6, label="MI gain (cells)")
    fig.suptitle(
        f"{world.map.name}: explored {world.explored_rate:.2f}, GP length scale {run.length_scale:g} cells, "
        f"{len(cand)} candidates",
        fontsize=11,
    )
    return fig


def mean_coverage(traces: list[list[tuple[float, float]]], grid: np.ndarray) -> np.ndarray:
    """(episodes, len(grid)) explored rate at each path length of ``grid`` (held after the end)."""
    out = np.zeros((len(traces), len(grid)))
    for i, trace in enumerate(traces):
        lengths = np.array([t[0] for t in trace])
        rates = np.array([t[1] for t in trace])
        index = np.searchsorted(lengths, grid, side="right") - 1
        out[i] = rates[np.maximum(index, 0)]
    return out


def coverage_figure(traces: dict[tuple[str, str], list], methods: list[str]):
    """Paper Fig. 6: explored rate against path length, one panel per map size, one curve per
    method (mean over episodes, band = 25-75 % of episodes)."""
    sizes = sorted({size for _, size in traces}, key=lambda s: [int(v) for v in s.split("x")])
    fig, axes = plt.subplots(1, len(sizes), figsize=(5.2 * len(sizes), 4.2), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, size in zip(axes[0], sizes):
        longest = max((t[-1][0] for m in methods for t in traces.get((m, size), []) if t), default=1.0)
        grid = np.linspace(0.0, max(longest, 1.0), 300)
        for k, method in enumerate(methods):
            group = traces.get((method, size))
            if not group:
                continue
            rates = mean_coverage(group, grid)
            colour = colours[k % len(colours)]
            ax.plot(grid, rates.mean(axis=0), label=f"{method} ({len(group)})", color=colour)
            low, high = np.percentile(rates, [25, 75], axis=0)
            ax.fill_between(grid, low, high, color=colour, alpha=0.15, linewidth=0)
        ax.axhline(0.95, color="grey", linestyle=":", linewidth=1)
        ax.set_title(f"{size} maps")
        ax.set_xlabel("path length (cells)")
        ax.set_ylabel("explored rate")
        ax.set_ylim(0, 1.02)
        ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    return fig


def paths_figure(grid_map: GridMap, methods: list[str], episodes: dict[str, list[dict]]):
    """Paper Fig. 7: the true map and each method's sequence of targets (rows = episodes).

    Cyan: start; magenta: end; blue: the lines between consecutive targets (not the driven path).
    """
    rows = max((len(v) for v in episodes.values()), default=1)
    fig, axes = plt.subplots(rows, len(methods), figsize=(3.2 * len(methods), 3.0 * rows), squeeze=False)
    picture = np.where(grid_map.occupied[..., None], BELIEF_COLOURS[1], BELIEF_COLOURS[0])
    for col, method in enumerate(methods):
        for row in range(rows):
            ax = axes[row, col]
            ax.imshow(picture, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if row >= len(episodes.get(method, [])):
                ax.axis("off")
                continue
            episode = episodes[method][row]
            points = np.array([episode["start"], *episode["targets"]])
            ax.plot(points[:, 1], points[:, 0], color="tab:blue", linewidth=1.0)
            ax.plot(points[0, 1], points[0, 0], "o", color="cyan", markersize=6, markeredgecolor="black")
            ax.plot(points[-1, 1], points[-1, 0], "o", color="magenta", markersize=6, markeredgecolor="black")
            stats = episode["row"]
            ax.set_title(f"{method}: {stats['path_length']:.0f} cells, {stats['explored_rate']:.2f}", fontsize=8)
    fig.suptitle(grid_map.name, fontsize=10)
    fig.tight_layout()
    return fig


def _cmd_candidates(args: argparse.Namespace) -> int:
    grid_map = load_map(args.map)
    world = ExplorationWorld(grid_map, sensor=BeamSensor(args.radius, args.beams), seed=args.seed)
    explore_until(world, args.rate)
    fig = candidates_figure(world, BOSource(), args.seed)
    save_figure_atomic(fig, args.out)
    plt.close(fig)
    print(f"wrote {args.out} ({grid_map.name}, explored {world.explored_rate:.2f})")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m lags_rl.plots", description="lags-rl figures")
    sub = parser.add_subparsers(dest="figure", required=True)
    cand = sub.add_parser("candidates", help="paper Fig. 3: BO candidate sampling on one map state")
    cand.add_argument("--map", required=True, type=Path, help="a PNG or HouseExpo JSON map")
    cand.add_argument("--seed", type=int, default=0, help="start cell and sampler seed")
    cand.add_argument("--rate", type=float, default=0.5, help="explore by nearest frontier up to this rate first")
    cand.add_argument("--radius", type=float, default=20.0)
    cand.add_argument("--beams", type=int, default=720)
    cand.add_argument("--out", type=Path, default=Path("fig3.png"))
    args = parser.parse_args(argv)
    try:
        return _cmd_candidates(args)
    except MapError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
