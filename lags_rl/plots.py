"""Figures: ``python -m lags_rl.plots candidates --map PNG [--seed S] [--rate R] --out fig3.png``,
``python -m lags_rl.plots maps-stream --seed 0 --count 24 --out docs/img/map_stream.png``,
``python -m lags_rl.plots curves [LABEL=]RUN_DIR ... --tags episode/team_return --out curves.png``
(training curves from the runs' TensorBoard events).

``candidates`` draws paper Fig. 3 for one map state: (a) the belief with the robot and its
local window, (b) the exact MI surface, (c) the GP mean after the Sobol samples, (d) after the
BO iterations, (e) the local round, (f) the chosen global (red) and local (blue) candidates.
"""

from __future__ import annotations

import argparse
import sys
import textwrap
from pathlib import Path

import matplotlib
import matplotlib.lines
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from envs import BeamSensor, ExplorationWorld, GridMap, MapError, load_map  # noqa: E402
from envs.atomic import atomic_path  # noqa: E402
from envs.candidates import BOSource, mi_surface  # noqa: E402
from envs.candidates.dense import surface_image  # noqa: E402
from envs.map_stream import MapStream, MapStreamConfig  # noqa: E402
from lags_rl.methods.nf import explore_until  # noqa: E402

BELIEF_COLOURS = np.array([[1.0, 1.0, 1.0], [0.15, 0.15, 0.15], [0.62, 0.62, 0.62]])  # free, occupied, unknown


def belief_rgb(world: ExplorationWorld) -> np.ndarray:
    """(H, W, 3) picture of the belief: free white, occupied dark, unknown grey."""
    return BELIEF_COLOURS[world.belief.array.astype(np.int64)]  # -1 (unknown) takes the last row


def save_figure_atomic(fig, path: Path, dpi: int = 120) -> None:
    """Save a matplotlib figure atomically, in the format of ``path``'s suffix (default PNG)."""
    path = Path(path)
    fmt = path.suffix[1:].lower() or matplotlib.rcParams["savefig.format"]
    with atomic_path(path) as tmp:  # a .tmp file: the format must be given
        fig.savefig(tmp, format=fmt, dpi=dpi, bbox_inches="tight")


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


_TAB20_ORDER = [*range(0, 20, 2), *range(1, 20, 2)]  # the ten strong tab20 colours first, then their light pairs
_LINE_STYLES = ["-", "--", "-.", ":"]


def method_styles(methods: list[str]) -> dict[str, tuple[tuple[float, ...], str]]:
    """A (colour, line style) per method, by its position in ``methods``: tab20 colours and four
    line styles, so the first 80 methods all get different pairs."""
    palette = plt.get_cmap("tab20").colors
    return {
        method: (palette[_TAB20_ORDER[k % 20]], _LINE_STYLES[(k + k // 20) % len(_LINE_STYLES)])
        for k, method in enumerate(methods)
    }


def _short_path(value: str) -> str:
    path = Path(value)
    return f"{path.parent.name}/{path.name}" if path.name == "checkpoint.pt" and path.parent.name else path.name


def wrap_label(label: str, width: int = 30) -> str:
    """A method label over lines of at most ``width`` characters, broken after its ``:`` options;
    a path-valued option (``checkpoint=dir/x.pt``) shows its file name only, or, for the
    ``checkpoint.pt`` every training run writes, its run folder too (``run/checkpoint.pt``), so
    two runs' checkpoints keep two legend entries."""
    name, *options = label.split(":")
    parts = [name] + [f"{key}={_short_path(value)}" if "/" in value else f"{key}={value}"
                      for key, _, value in (option.partition("=") for option in options)]
    lines = [parts[0]]
    for part in parts[1:]:
        if len(lines[-1]) + 1 + len(part) <= width:
            lines[-1] += ":" + part
        else:
            lines[-1] += ":"
            lines.append(part)
    return "\n".join(piece for line in lines for piece in textwrap.wrap(line, width, break_on_hyphens=False))


def coverage_figure(traces: dict[tuple[str, str], list], methods: list[str]):
    """Paper Fig. 6: explored rate against path length, one panel per map size, one curve per
    method (mean over episodes, light band = 25-75 % of episodes), one legend for all panels
    right of them; every method has its own colour and line style (:func:`method_styles`)."""
    sizes = sorted({size for _, size in traces}, key=lambda s: [int(v) for v in s.split("x")])
    fig, axes = plt.subplots(1, len(sizes), figsize=(4.6 * len(sizes) + 2.6, 4.0), squeeze=False,
                             layout="constrained")
    styles = method_styles(methods)
    for ax, size in zip(axes[0], sizes):
        longest = max((t[-1][0] for m in methods for t in traces.get((m, size), []) if t), default=1.0)
        grid = np.linspace(0.0, max(longest, 1.0), 300)
        counts = set()
        for method in methods:
            group = traces.get((method, size))
            if not group:
                continue
            counts.add(len(group))
            rates = mean_coverage(group, grid)
            colour, style = styles[method]
            ax.plot(grid, rates.mean(axis=0), color=colour, linestyle=style, linewidth=1.4, label=method)
            low, high = np.percentile(rates, [25, 75], axis=0)
            ax.fill_between(grid, low, high, color=colour, alpha=0.07, linewidth=0)
        ax.axhline(0.95, color="black", linestyle=(0, (1, 3)), linewidth=0.8, alpha=0.6)
        episodes = f", {counts.pop()} episodes per method" if len(counts) == 1 else ""
        ax.set_title(f"{size} maps{episodes}", fontsize=10)
        ax.set_xlabel("path length (cells)")
        ax.set_ylabel("explored rate")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.25, linewidth=0.5)
    handles = [plt.Line2D([], [], color=colour, linestyle=style, linewidth=1.6) for colour, style in styles.values()]
    fig.legend(handles, [wrap_label(m, 36) for m in methods], loc="outside right upper", fontsize=8,
               handlelength=3.2, frameon=False)
    return fig


def _episode_panels(grid_map: GridMap, methods: list[str], episodes: dict[str, list[dict]], panel: float,
                    extra_height: float):
    """The grid of a paths figure (columns = methods, rows = episodes) on the true map: the figure,
    and for every panel that shows an episode ``(ax, episode, header)`` (``header``: the method's
    label above the top row, else ""); panels without an episode are blanked."""
    rows = max((len(v) for v in episodes.values()), default=1)
    h, w = grid_map.shape
    header_lines = max((wrap_label(m).count("\n") + 1 for m in methods), default=1)  # labels over the top row
    height = (panel * h / w + 0.25) * rows + 0.13 * header_lines + extra_height
    fig, axes = plt.subplots(rows, len(methods), figsize=(panel * len(methods), height), squeeze=False,
                             layout="constrained")
    picture = np.where(grid_map.occupied[..., None], BELIEF_COLOURS[1], BELIEF_COLOURS[0])
    shown = []
    for col, method in enumerate(methods):
        for row in range(rows):
            ax = axes[row, col]
            ax.imshow(picture, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if col == 0:
                ax.set_ylabel(f"episode {row}", fontsize=8)
            header = wrap_label(method) + "\n" if row == 0 else ""
            if row >= len(episodes.get(method, [])):
                ax.set_title(header, fontsize=7.5)
                ax.axis("off")
                continue
            shown.append((ax, episodes[method][row], header))
    return fig, shown


def paths_figure(grid_map: GridMap, methods: list[str], episodes: dict[str, list[dict]]):
    """Paper Fig. 7: the true map and the path each method drove (columns = methods, rows =
    episodes). An episode is a dict with ``driven_cells`` ((N, 2) cells, start first),
    ``targets`` and ``row`` (its ``path_length`` and ``explored_rate``).

    Blue: the driven path through the centres of its cells (so it never crosses a wall); orange
    dots: the targets; cyan: start; magenta: end. The top row's titles carry the method label.
    """
    # 2.5 inches a panel: a dozen methods stay ~300 px a panel at 120 dpi
    fig, panels = _episode_panels(grid_map, methods, episodes, panel=2.5, extra_height=0.35)
    for ax, episode, header in panels:
        cells = np.asarray(episode["driven_cells"]).reshape(-1, 2)
        targets = np.asarray(episode["targets"]).reshape(-1, 2)
        ax.plot(cells[:, 1], cells[:, 0], color="tab:blue", linewidth=1.0, alpha=0.8, solid_joinstyle="round")
        ax.plot(targets[:, 1], targets[:, 0], "o", color="tab:orange", markersize=2.5, markeredgewidth=0)
        ax.plot(cells[0, 1], cells[0, 0], "o", color="cyan", markersize=5, markeredgecolor="black")
        ax.plot(cells[-1, 1], cells[-1, 0], "o", color="magenta", markersize=5, markeredgecolor="black")
        stats = episode["row"]
        ax.set_title(f"{header}{stats['path_length']:.0f} cells, explored {stats['explored_rate']:.2f}",
                     fontsize=7.5)
    fig.suptitle(f"{grid_map.name}: driven paths (blue), targets (orange), start (cyan), end (magenta)", fontsize=10)
    return fig


def scaling_figure(rows: list[dict], methods: list[str]):
    """Makespan to 95 % explored against the number of robots, one panel per map size, one
    line per method (its style from :func:`method_styles`), from the team summary rows
    (``method``, ``robots``, ``size``, ``makespan_to_95``: mean over the episodes that reached
    95 %, ``reached_95``). A thin dotted line of the same colour is perfect scaling from the
    method's 1-robot value (``T_1 / N``); a point whose episodes did not all reach 95 % is hollow.
    """
    sizes = sorted({r["size"] for r in rows}, key=lambda s: [int(v) for v in s.split("x")]) or ["-"]
    fig, axes = plt.subplots(1, len(sizes), figsize=(4.4 * len(sizes) + 2.4, 3.8), squeeze=False,
                             layout="constrained")
    styles = method_styles(methods)
    counts = sorted({int(r["robots"]) for r in rows}) or [1]
    for ax, size in zip(axes[0], sizes):
        episodes = set()
        for method in methods:
            mine = sorted((r for r in rows if r["size"] == size and r["method"] == method and r["makespan_to_95"] is not None),
                          key=lambda r: r["robots"])
            if not mine:
                continue
            episodes.update(r["episodes"] for r in mine)
            colour, style = styles[method]
            n = np.array([r["robots"] for r in mine])
            t = np.array([r["makespan_to_95"] for r in mine])
            ax.plot(n, t, color=colour, linestyle=style, linewidth=1.5, label=method)
            full = np.array([r["reached_95"] >= 1.0 for r in mine])
            ax.plot(n[full], t[full], "o", color=colour, markersize=5)
            ax.plot(n[~full], t[~full], "o", markerfacecolor="white", markeredgecolor=colour, markersize=5)
            one = [r["makespan_to_95"] for r in mine if r["robots"] == 1]
            if one and len(counts) > 1:
                grid = np.linspace(1, max(counts), 50)
                ax.plot(grid, one[0] / grid, color=colour, linestyle=":", linewidth=0.8, alpha=0.5)
        each = f", {episodes.pop()} episodes per point" if len(episodes) == 1 else ""
        ax.set_title(f"{size} maps{each}", fontsize=10)
        ax.set_xticks(counts)
        ax.set_xlabel("robots")
        ax.set_ylabel("makespan to 95 % explored (cells of time)")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.25, linewidth=0.5)
    handles = [plt.Line2D([], [], color=c, linestyle=ls, marker="o", markersize=4, linewidth=1.5) for c, ls in styles.values()]
    handles.append(plt.Line2D([], [], color="grey", linestyle=":", linewidth=0.8))
    fig.legend(handles, [wrap_label(m, 36) for m in methods] + ["T(1 robot) / N"], loc="outside right upper",
               fontsize=8, handlelength=3.2, frameon=False)
    return fig


def robot_colours(n: int) -> list[tuple[float, ...]]:
    """One colour per robot, the palette of the env's render and the TensorBoard pictures
    (:data:`envs.multi_robot.ROBOT_COLOURS`: red, blue, green, purple, orange, ...), for matplotlib."""
    from envs.multi_robot import ROBOT_COLOURS

    return [tuple(ROBOT_COLOURS[i % len(ROBOT_COLOURS)] / 255.0) for i in range(n)]


def team_paths_figure(grid_map: GridMap, methods: list[str], episodes: dict[str, list[dict]], robots: int):
    """The paths of team episodes on the true map, one colour per robot (columns = methods, rows
    = episodes). An episode is a dict with ``robot_cells`` (per robot (N, 2) cells, start first),
    ``robot_targets`` and ``row`` (``makespan``, ``path_length``, ``explored_rate``). Circles:
    starts; squares: ends; small dots: targets. Robot i is drawn shifted by a fraction of a cell
    (0.3 * (i - (N - 1) / 2) down and right) so that robots driving the same cells stay visible."""
    fig, panels = _episode_panels(grid_map, methods, episodes, panel=2.6, extra_height=0.6)
    colours = robot_colours(robots)
    for ax, episode, header in panels:
        for i, (cells, targets) in enumerate(zip(episode["robot_cells"], episode["robot_targets"])):
            shift = 0.3 * (i - (robots - 1) / 2)  # robots on one corridor stay side by side
            cells = np.asarray(cells).reshape(-1, 2) + shift
            targets = np.asarray(targets).reshape(-1, 2) + shift
            colour = colours[i]
            ax.plot(cells[:, 1], cells[:, 0], color=colour, linewidth=1.1, alpha=0.85, solid_joinstyle="round")
            ax.plot(targets[:, 1], targets[:, 0], "o", color=colour, markersize=2.2, markeredgewidth=0)
            ax.plot(cells[0, 1], cells[0, 0], "o", color=colour, markersize=5.5, markeredgecolor="black",
                    markeredgewidth=0.7)
            ax.plot(cells[-1, 1], cells[-1, 0], "s", color=colour, markersize=5, markeredgecolor="black",
                    markeredgewidth=0.7)
        stats = episode["row"]
        ax.set_title(f"{header}makespan {stats['makespan']:.0f}, total {stats['path_length']:.0f}, "
                     f"explored {stats['explored_rate']:.2f}", fontsize=7)
    handles = [plt.Line2D([], [], color=c, linewidth=2) for c in colours]
    handles += [plt.Line2D([], [], marker="o", color="white", markerfacecolor="lightgrey", markeredgecolor="black"),
                plt.Line2D([], [], marker="s", color="white", markerfacecolor="lightgrey", markeredgecolor="black")]
    fig.legend(handles, [f"robot {i}" for i in range(robots)] + ["start", "end"], loc="outside lower center",
               ncol=robots + 2, fontsize=8, frameon=False)
    fig.suptitle(f"{grid_map.name}: {robots} robot{'s' if robots > 1 else ''}, driven paths (one colour per robot), "
                 "makespan and total path in cells", fontsize=10)
    return fig


def map_stream_figure(stream: MapStream, count: int, cols: int = 6):
    """The first ``count`` maps of ``stream``, all at one scale (a panel spans the largest size
    the stream draws), each titled with its index, style and size; returns the figure."""
    rows = -(-count // cols)
    side = max(stream.max_shape)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.75 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for i, ax in zip(range(count), axes.ravel()):
        occ, style, _ = stream.draw(i)
        h, w = occ.shape
        ax.imshow(np.where(occ, 0.15, 1.0), cmap="gray", vmin=0, vmax=1, interpolation="nearest",
                  extent=(0, w, h, 0))
        ax.add_patch(plt.Rectangle((0, 0), w, h, fill=False, lw=0.6, ec="0.5"))
        ax.set_xlim(-1, side + 1)
        ax.set_ylim(side + 1, -1)
        ax.set_title(f"{i}: {style} {h}x{w}", fontsize=9)
    lo, hi = stream.config.size_range
    fig.suptitle(f"The training map stream (seed {stream.seed}, lane {stream.lane}): {count} maps, sides {lo}-{hi} "
                 f"cells, one scale (the panel is {side} x {side})", fontsize=11)
    fig.tight_layout()
    return fig


def read_scalars(run_dir: Path, tag: str) -> tuple[np.ndarray, np.ndarray]:
    """(frames, values) of one TensorBoard scalar of a training run's folder (every event file in
    it, in step order); a one-line ValueError naming the folder if it holds no such curve."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted(Path(run_dir).glob("events.out.tfevents*"))
    if not files:
        raise ValueError(f"{run_dir}: no TensorBoard events (a training run's folder holds events.out.tfevents.*)")
    points = []
    for path in files:
        events = EventAccumulator(str(path), size_guidance={"scalars": 0})
        events.Reload()
        if tag in events.Tags()["scalars"]:
            points += [(e.step, e.value) for e in events.Scalars(tag)]
    if not points:
        raise ValueError(f"{run_dir}: no scalar {tag!r} in its TensorBoard events")
    points.sort(key=lambda p: p[0])
    return np.array([p[0] for p in points]), np.array([p[1] for p in points], dtype=float)


def curves_figure(runs: dict[str, Path], tags: list[str], window: int = 200):
    """One panel per TensorBoard ``tag``, one line per run: the running mean over ``window``
    points (episodes for ``episode/*``, updates for ``train/*``) against the frames trained. A
    run without a tag (``train/teacher_agreement`` of a run without a teacher) is left out of that
    panel; a tag no run has is an error. One legend for every panel, below them, so that it covers
    no curve."""
    fig, axes = plt.subplots(1, len(tags), figsize=(4.2 * len(tags), 3.4 + 0.22 * len(runs)), squeeze=False,
                             layout="constrained")
    colours = dict(zip(runs, plt.cm.tab10.colors))  # one colour per run in every panel
    for ax, tag in zip(axes[0], tags):
        curves = {}
        for label, run_dir in runs.items():
            try:
                curves[label] = read_scalars(run_dir, tag)
            except ValueError:
                if len(runs) == 1 or label == list(runs)[-1] and not curves:
                    raise
        for label, (frames, values) in curves.items():
            colour = colours[label]
            w = max(1, min(window, len(values)))
            smooth = np.convolve(values, np.ones(w) / w, mode="valid")
            ax.plot(frames[w - 1:], smooth, color=colour, label=label, linewidth=1.4)
        ax.set_title(tag, fontsize=10)
        ax.set_xlabel("frames (decisions)")
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x / 1000:g}k"))
        ax.grid(alpha=0.3)
    handles = [matplotlib.lines.Line2D([], [], color=colours[label], linewidth=1.4) for label in runs]
    fig.legend(handles, list(runs), loc="outside lower center", ncols=min(len(runs), 3), fontsize=8, frameon=False)
    fig.suptitle(f"running means over {window} points", fontsize=9)
    return fig


def _cmd_curves(args: argparse.Namespace) -> int:
    runs = {}
    for spec in args.runs:
        label, _, folder = spec.rpartition("=")
        runs[label or Path(folder).name] = Path(folder)
    fig = curves_figure(runs, args.tags.split(","), args.window)
    save_figure_atomic(fig, args.out, dpi=args.dpi)
    plt.close(fig)
    print(f"wrote {args.out} ({len(runs)} runs, {args.tags})")
    return 0


def _cmd_maps_stream(args: argparse.Namespace) -> int:
    if args.count < 1 or args.cols < 1:
        raise ValueError(f"--count and --cols must be >= 1, got {args.count}, {args.cols}")
    stream = MapStream(MapStreamConfig(share=1.0, size_range=tuple(args.size_range)), seed=args.seed, lane=(0, 0))
    fig = map_stream_figure(stream, args.count, args.cols)
    save_figure_atomic(fig, args.out, dpi=args.dpi)
    plt.close(fig)
    print(f"wrote {args.out} ({args.count} maps of the stream, seed {args.seed})")
    return 0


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
    cand.set_defaults(func=_cmd_candidates)
    stream = sub.add_parser("maps-stream", help="a grid of the training map stream's first maps (envs.map_stream)")
    stream.add_argument("--seed", type=int, default=0, help="the run seed of the stream (lane: worker 0 of a new run)")
    stream.add_argument("--count", type=int, default=24, help="maps to draw (default 24)")
    stream.add_argument("--cols", type=int, default=6, help="panels per row (default 6)")
    stream.add_argument("--size-range", type=int, nargs=2, default=[40, 160], metavar=("LO", "HI"),
                        help="map sides in cells (default 40 160, map_stream.size_range's default)")
    stream.add_argument("--dpi", type=int, default=80)
    stream.add_argument("--out", type=Path, default=Path("map_stream.png"))
    stream.set_defaults(func=_cmd_maps_stream)
    curves = sub.add_parser("curves", help="training curves of runs from their TensorBoard events")
    curves.add_argument("runs", nargs="+", help="run folders (logger.log_dir/logger.run_name), each as LABEL=FOLDER or FOLDER")
    curves.add_argument("--tags", default="episode/team_return,episode/explored_rate",
                        help="comma-separated TensorBoard scalars, one panel each (default: %(default)s)")
    curves.add_argument("--window", type=int, default=200, help="running-mean window in points (default 200)")
    curves.add_argument("--dpi", type=int, default=100)
    curves.add_argument("--out", type=Path, default=Path("curves.png"))
    curves.set_defaults(func=_cmd_curves)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (MapError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
