"""Pictures a reader can trust: driven paths in paths_<map>.png, a dozen methods on coverage.png,
the TensorBoard rollout image, and one event folder per training run."""

from __future__ import annotations

import types

import matplotlib.pyplot as plt
import numpy as np
import pytest
import torch
from kit import two_rooms
from matplotlib.colors import to_hex
from tensordict import TensorDict

from envs.planning import path_length
from lags_rl.evaluation import Job, run_episode
from lags_rl.methods import EpisodeSettings, make_method
from lags_rl.monitor import RunLogger
from lags_rl.plots import coverage_figure, paths_figure, wrap_label

LONG_LABELS = ["lags-fixed:omega=0:late_omega=0.5:switch_at=0.8",
               "lags:checkpoint=checkpoints/lags_sizes_gain.pt:learned_stop=false"]


def crosses_a_wall(grid_map, a, b) -> bool:
    """Whether the straight segment between two cells passes over a wall cell."""
    points = np.rint(np.linspace(a, b, 200)).astype(int)
    return bool(grid_map.occupied[points[:, 0], points[:, 1]].any())


def assert_driven(grid_map, start, targets, cells):
    """8-connected free cells from the start through every target in order, no corner cut."""
    cells = np.asarray(cells)
    steps = np.diff(cells, axis=0)
    assert cells[0].tolist() == list(start)
    assert np.abs(steps).max() == 1
    assert not grid_map.occupied[cells[:, 0], cells[:, 1]].any()
    diagonal = np.abs(steps).sum(axis=1) == 2
    assert not grid_map.occupied[cells[:-1][diagonal, 0], cells[1:][diagonal, 1]].any()
    assert not grid_map.occupied[cells[1:][diagonal, 0], cells[:-1][diagonal, 1]].any()
    at = 0
    for target in targets:  # the targets come up in order along the path
        at += int(np.flatnonzero((cells[at:] == target).all(axis=1))[0])
    assert cells[-1].tolist() == list(targets[-1])


@pytest.fixture(scope="module")
def episodes():
    """nf, ls and the oracle on two rooms with a one-cell door, as the evaluation runs them."""
    grid_map = two_rooms(8, 10, door=1)
    settings = EpisodeSettings(sensor_radius=4, sensor_beams=180)
    out = {}
    for method in ("nf", "ls", "oracle"):
        job = Job(method, "two_rooms.png", grid_map.name, 0, (8, 1), 0)
        out[method] = [{"start": job.start, **run_episode(make_method(method), job, grid_map, settings)}]
    return grid_map, out


def test_episodes_carry_the_driven_cells_through_every_target(episodes):
    grid_map, by_method = episodes
    for method, (episode,) in by_method.items():
        points = [episode["start"], *episode["targets"]]
        assert any(crosses_a_wall(grid_map, a, b) for a, b in zip(points[:-1], points[1:])), method
        assert_driven(grid_map, episode["start"], episode["targets"], episode["driven_cells"])
        assert path_length(episode["driven_cells"]) == pytest.approx(episode["row"]["path_length"]), method


def test_paths_figure_draws_the_driven_cells_and_titles_do_not_overlap(episodes):
    grid_map, by_method = episodes
    methods = [*by_method, *LONG_LABELS, *(f"nf:variant={k}" for k in range(8))]  # 13 columns
    shown = {m: by_method.get(m, by_method["nf"]) for m in methods}
    fig = paths_figure(grid_map, methods, shown)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    axes = fig.axes
    for ax, method in zip(axes, methods):
        path = ax.get_lines()[0]
        drawn = np.stack([path.get_ydata(), path.get_xdata()], axis=1)
        assert np.array_equal(drawn, shown[method][0]["driven_cells"])
        assert not grid_map.occupied[drawn[:, 0].astype(int), drawn[:, 1].astype(int)].any()
    titles = [ax.title.get_window_extent(renderer) for ax in axes]
    assert not any(a.overlaps(b) for a, b in zip(titles[:-1], titles[1:]))
    assert all(title.x1 - title.x0 <= ax.get_window_extent(renderer).width * 1.1 for title, ax in zip(titles, axes))
    plt.close(fig)


def test_wrap_label_keeps_lines_short_and_shows_checkpoint_file_names():
    assert wrap_label("nf") == "nf"
    assert wrap_label(LONG_LABELS[0]) == "lags-fixed:omega=0:\nlate_omega=0.5:switch_at=0.8"
    wrapped = wrap_label(LONG_LABELS[1])
    assert "lags_sizes_gain.pt" in wrapped and "checkpoints/" not in wrapped
    assert max(len(line) for line in wrapped.splitlines()) <= 30
    runs = [wrap_label(f"lags-pointer:checkpoint=runs/{run}/checkpoint.pt") for run in ("a_run", "b_run")]
    assert runs[0] != runs[1] and "a_run/checkpoint.pt" in runs[0].replace("\n", "")  # two runs, two entries


def test_coverage_figure_tells_a_dozen_methods_apart_with_one_legend_outside():
    rng = np.random.default_rng(0)
    methods = ["nf", "mi", "ls", "oracle", "gs", *LONG_LABELS, *(f"lags-fixed:omega={w}" for w in range(5))]
    traces = {}
    for method in methods:
        for size in ("60x80", "95x95"):
            traces[(method, size)] = [list(zip(np.cumsum(rng.random(20) * 10).tolist(), np.linspace(0.1, 1, 20)))
                                      for _ in range(3)]
    fig = coverage_figure(traces, methods)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    styles = []
    for ax in fig.axes:
        assert ax.get_legend() is None
        lines = [line for line in ax.get_lines() if line.get_label() in methods]
        assert [line.get_label() for line in lines] == methods
        styles.append([(to_hex(line.get_color()), line.get_linestyle()) for line in lines])
    assert len(set(styles[0])) == 12 and len({colour for colour, _ in styles[0]}) == 12
    assert len({style for _, style in styles[0]}) >= 3
    assert styles[0] == styles[1]  # a method looks the same in every panel
    (legend,) = fig.legends
    assert len(legend.get_texts()) == 12
    box = legend.get_window_extent(renderer)
    assert not any(box.overlaps(ax.get_window_extent(renderer)) for ax in fig.axes)
    assert fig.bbox.x0 <= box.x0 and box.x1 <= fig.bbox.x1
    plt.close(fig)


class RecordingWriter:
    def __init__(self) -> None:
        self.images = []

    def add_image(self, tag, image, step, dataformats="CHW"):
        self.images.append((tag, np.asarray(image), step, dataformats))


def test_rollout_image_is_cropped_to_the_map_upscaled_and_shows_the_last_episode_path():
    h, w = 12, 16  # the map, padded to 20 x 24 with occupied cells
    image = torch.zeros(5, 3, 20, 24)
    image[:, 0] = 1.0
    image[:, 0, 1 : h - 1, 1 : w - 1] = 0.5  # unknown inside the outer wall
    image[:, 0, 1 : h - 1, 1:11] = 0.0  # known free
    image[:, 0, 1:9, 5] = 1.0  # a known wall, open below row 8
    positions = torch.tensor([[3, 9], [4, 9], [2, 2], [2, 7], [8, 7]])  # an episode ends at step 1
    done = torch.tensor([False, True, False, False, False]).reshape(5, 1)
    batch = TensorDict({
        "image": image,
        "position": positions,
        "candidate_points": torch.tensor([[4, 12], [5, 13], [0, 0]]).expand(5, 3, 2),
        "candidate_mask": torch.tensor([True, True, False]).expand(5, 3),
        ("next", "done"): done,
    }, batch_size=[5])
    writer = RecordingWriter()
    RunLogger(types.SimpleNamespace(experiment=writer), config=None).log_rollout_image({"frames": 40}, batch)
    ((tag, picture, step, dataformats),) = writer.images
    assert (step, dataformats, picture.dtype) == (40, "HWC", np.uint8)
    scale = picture.shape[0] // h
    assert picture.shape == (h * scale, w * scale, 3) and 400 <= max(picture.shape) <= 600

    def cell(r, c):  # the block of one map cell
        return picture[r * scale : (r + 1) * scale, c * scale : (c + 1) * scale].reshape(-1, 3)

    def centre(r, c):
        return tuple(picture[r * scale + scale // 2, c * scale + scale // 2])

    red = (220, 30, 30)
    assert (cell(0, 0) == 0).all() and (cell(3, 13) == cell(3, 13)[0]).all()  # wall black, unknown even grey
    assert 100 < cell(3, 13)[0, 0] < 150
    assert (cell(3, 9) == 255).all() and (cell(4, 9) == 255).all()  # the earlier episode is not drawn
    assert all((cell(r, 5) == 0).all() for r in range(1, 9))  # (2, 2) -> (2, 7) goes round the wall ...
    assert (cell(9, 5) == red).all(axis=1).any() or (cell(10, 5) == red).all(axis=1).any()  # ... below it
    assert centre(5, 7) == red  # and on to (8, 7)
    assert (cell(2, 7) == (130, 0, 0)).all(axis=1).any()  # a decision position
    assert (cell(2, 2) == (0, 200, 230)).all(axis=1).any() and (cell(8, 7) == (230, 0, 230)).all(axis=1).any()
    assert (cell(4, 12) == (25, 75, 255)).all() and (cell(5, 13) == (25, 75, 255)).all()


def test_log_config_keeps_one_event_folder_with_the_hparams(tmp_path):
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
    from torchrl.record.loggers.tensorboard import TensorboardLogger

    from lags_rl.config import load_config

    logger = RunLogger(TensorboardLogger(exp_name="run", log_dir=str(tmp_path)), load_config(None, []))
    logger.log_config()
    logger.close()
    files = list(tmp_path.rglob("events.out.tfevents*"))
    assert {f.parent for f in files} == {tmp_path / "run"}
    assert not [p for p in (tmp_path / "run").iterdir() if p.is_dir()]
    values = [v for f in files for event in EventFileLoader(str(f)).Load() for v in event.summary.value]
    assert {v.metadata.plugin_data.plugin_name for v in values} >= {"text", "hparams"}


def test_training_curves_are_read_from_the_runs_tensorboard_events_and_drawn(tmp_path, capsys):
    from torch.utils.tensorboard import SummaryWriter

    from lags_rl.plots import main, read_scalars

    for name, offset in (("a", 0.0), ("b", 1.0)):
        writer = SummaryWriter(str(tmp_path / name))
        for step in range(30):
            writer.add_scalar("episode/team_return", offset + step, global_step=10 * step)
        writer.close()
    frames, values = read_scalars(tmp_path / "b", "episode/team_return")
    assert frames.tolist() == [10 * s for s in range(30)] and values.tolist() == [1.0 + s for s in range(30)]
    out = tmp_path / "curves.png"
    assert main(["curves", f"first={tmp_path / 'a'}", str(tmp_path / "b"), "--tags", "episode/team_return",
                 "--window", "5", "--out", str(out)]) == 0
    assert out.stat().st_size > 5000
    assert main(["curves", str(tmp_path / "a"), "--tags", "episode/missing", "--out", str(out)]) == 1
    assert "no scalar 'episode/missing'" in capsys.readouterr().err


def test_training_curves_have_one_legend_below_the_panels_that_covers_no_curve(tmp_path):
    """Three runs, two panels: no panel holds a legend; the figure's one legend names every run
    in its colour and lies below every panel (a legend in the first panel hid its curves)."""
    from torch.utils.tensorboard import SummaryWriter

    from lags_rl.plots import curves_figure

    runs = {}
    for k, name in enumerate(("first run", "second run", "a third run with a long name")):
        writer = SummaryWriter(str(tmp_path / str(k)))
        for step in range(40):
            writer.add_scalar("episode/makespan", 300.0 - k * 20 + step, global_step=10 * step)
            writer.add_scalar("train/entropy", 1.0 + k, global_step=10 * step)
        writer.close()
        runs[name] = tmp_path / str(k)
    fig = curves_figure(runs, ["episode/makespan", "train/entropy"], window=5)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    assert all(ax.get_legend() is None for ax in fig.axes)
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == list(runs)
    colours = [to_hex(line.get_color()) for line in fig.axes[0].get_lines()]
    assert [to_hex(h.get_color()) for h in legend.legend_handles] == colours and len(set(colours)) == 3
    box = legend.get_window_extent(renderer)
    assert all(box.y1 <= ax.get_window_extent(renderer).y0 for ax in fig.axes)
    assert fig.bbox.x0 <= box.x0 and box.x1 <= fig.bbox.x1 and fig.bbox.y0 <= box.y0
    plt.close(fig)
