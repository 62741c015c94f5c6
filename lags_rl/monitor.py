"""What a training run writes to TensorBoard (``runs/<name>/``).

Every update (``train/...``): each loss term, the total, the entropy and each head's
(``entropy_omega``, ``entropy_stop``; the candidate pointer has one head, ``entropy``), the policy
lag ``log_ratio`` (mean of log pi_current(a) - the stored log-prob, before the step), the learning
rate, the gradient norm, frames/s; and (``policy/...``) the omega distribution, the stop rate and
the share of steps where omega mattered (``omega_matters_rate``, the steps whose omega term
``loss.mask_omega`` keeps). Every finished episode: its
return, path length, explored rate, efficiency, steps and whether it ended by the stop action.
Every ``image_every`` updates: a picture of the batch's last belief with the robot's path and the
candidates. Every ``eval_every`` updates: the deterministic policy on the evaluation maps,
computed as ``python -m lags_rl.evaluate`` computes ``summary_by_size.csv`` (path length to 95 %
against nearest frontier from the same starts, a ratio of sums), per map size
(``eval/<HxW>/...``) and over all evaluation maps (``eval/...``). Once: the config as text
and hparams.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from envs import find_maps, load_map

from .config import TrainConfig, dump_config, to_dict
from .evaluation import add_sizes, make_jobs, run_episode, summarise
from .methods import EpisodeSettings, LagsMethod, make_method

# summary_by_size.csv column -> TensorBoard tag under eval/ (and eval/<size>/)
EVAL_SCALARS = {
    "path_length": "path_length",
    "explored_rate": "explored_rate",
    "path_length_to_95": "path_length_to_95",
    "reached_95": "reached_95",
    "ratio_to_nf_95": "path_to_95_vs_nf",
}


class RunLogger:
    """Thin layer over torchrl's TensorboardLogger (its SummaryWriter for text and images)."""

    def __init__(self, logger, config: TrainConfig) -> None:
        self.logger = logger
        self.writer = logger.experiment
        self.config = config
        self._eval: tuple[list, list, list] | None = None  # evaluation maps, jobs, NF rows

    def log_config(self) -> None:
        """The config as YAML text, and its scalar settings as hparams (``section.key``), both in
        the run's own event file: ``SummaryWriter.add_hparams`` would write them into a timestamped
        sub-folder, a second run in TensorBoard. The hparams' metrics are the run's eval scalars."""
        from torch.utils.tensorboard.summary import hparams

        self.writer.add_text("config", "```yaml\n" + dump_config(self.config) + "\n```", 0)
        flat: dict[str, Any] = {}

        def add(prefix: str, value: Any) -> None:
            if isinstance(value, dict):
                for key, item in value.items():
                    add(f"{prefix}.{key}" if prefix else str(key), item)
            elif isinstance(value, (int, float, str, bool)):
                flat[prefix] = value

        add("", to_dict(self.config))
        metrics = dict.fromkeys(["eval/path_to_95_vs_nf", "eval/explored_rate", "eval/path_length"], 0.0)
        try:
            for summary in hparams(flat, metrics):  # experiment, session start, session end
                self.writer.file_writer.add_summary(summary)
        except Exception:  # noqa: BLE001 - hparams are a convenience; never stop a run for them
            pass

    def log_update(self, counters: dict[str, int], stats: dict[str, float], batch: TensorDictBase,
                   episodes: dict[str, torch.Tensor]) -> None:
        step = counters["frames"]
        for name, value in stats.items():
            self.logger.log_scalar(f"train/{name}", value, step=step)
        omega = batch.get(("action", "omega")).reshape(-1)
        stop = batch.get(("action", "stop")).reshape(-1)
        self.writer.add_histogram("policy/omega", omega, step)
        self.logger.log_scalar("policy/omega_mean", float(omega.mean()), step=step)
        self.logger.log_scalar("policy/stop_rate", float(stop.float().mean()), step=step)
        matters = batch.get(("next", "omega_matters"), None)
        if matters is not None:
            self.logger.log_scalar("policy/omega_matters_rate", float(matters.float().mean()), step=step)
        self.log_progress(counters, episodes)

    def log_rollout_image(self, counters: dict[str, int], batch: TensorDictBase, size: int = 480) -> None:
        """The batch's last belief (free white, unknown grey, wall black) cropped to the map, the
        last episode's driven path (red line, :func:`driven_path`) through its decision positions
        (dark red cells), its start cyan, the robot magenta, the last candidates blue; upscaled by an
        integer factor, nearest neighbour, to about ``size`` pixels."""
        image = batch.get("image")
        images = image.reshape(-1, *image.shape[-3:])
        k = batch.get("candidate_mask").shape[-1]
        rgb = belief_rgb(images[-1, 0].numpy())
        stops = batch.get("position").reshape(-1, 2).numpy()[last_episode_start(batch):]
        driven = driven_path(images[last_episode_start(batch):, 0].numpy(), stops)
        mask = batch.get("candidate_mask").reshape(-1, k)[-1].numpy()
        candidates = batch.get("candidate_points").reshape(-1, k, 2)[-1].numpy()[mask]
        dark_red, cyan, magenta, blue = (130, 0, 0), (0, 200, 230), (230, 0, 230), (25, 75, 255)
        rgb[stops[:, 0], stops[:, 1]] = dark_red
        rgb[candidates[:, 0], candidates[:, 1]] = blue
        rgb[stops[0, 0], stops[0, 1]] = cyan
        rgb[stops[-1, 0], stops[-1, 1]] = magenta
        picture = upscaled_with_paths(rgb, [(driven, (220, 30, 30))], size)
        self.writer.add_image("rollout/belief_path_candidates", picture, counters["frames"], dataformats="HWC")

    def log_progress(self, counters: dict[str, int], episodes: dict[str, torch.Tensor]) -> None:
        """The counters, and every finished episode's values under ``episode/``."""
        step = counters["frames"]
        self.logger.log_scalar("progress/updates", counters["updates"], step=step)
        self.logger.log_scalar("progress/episodes", counters["episodes"], step=step)
        for name, values in episodes.items():
            for value in values.tolist():
                self.logger.log_scalar(f"episode/{name}", value, step=step)

    def log_evaluation(self, counters: dict[str, int], agent) -> None:
        """The deterministic policy on the evaluation maps, computed exactly as
        ``python -m lags_rl.evaluate --methods nf,<lags|gs> --maps <eval_maps> --episodes
        <eval_episodes> --seed <seed>`` computes ``summary_by_size.csv`` (same starts, same random
        numbers, same ratio of sums to NF), per map size and over all evaluation maps."""
        label = "lags" if self.config.scoring.use_local else "gs"
        env = self.config.env
        settings = EpisodeSettings(sensor_radius=env.sensor_radius, sensor_beams=env.sensor_beams, rho=env.rho)
        if self._eval is None:  # the starts and the NF reference episodes, computed once
            maps = [(path, load_map(path)) for path in find_maps(self.config.logger.eval_maps)]
            jobs = make_jobs(maps, ["nf", label], self.config.logger.eval_episodes, self.config.seed)
            nf, by_name = make_method("nf"), {m.name: m for _, m in maps}
            reference = [run_episode(nf, job, by_name[job.map_name], settings)["row"] for job in jobs if job.method == "nf"]
            self._eval = ([m for _, m in maps], [job for job in jobs if job.method == label], reference)
        grid_maps, jobs, reference = self._eval
        by_name = {m.name: m for m in grid_maps}
        method = LagsMethod.from_policy(agent.get_policy_operator(), self.config)
        rows = reference + [run_episode(method, job, by_name[job.map_name], settings)["row"] for job in jobs]
        rows = add_sizes(rows, grid_maps)
        step = counters["frames"]
        for group, key in ((rows, "size"), ([{**r, "all": "all"} for r in rows], "all")):
            for summary in summarise(group, key):
                if summary["method"] != label:
                    continue
                prefix = "eval" if key == "all" else f"eval/{summary['map']}"  # summarise keeps the group in "map"
                for field, tag in EVAL_SCALARS.items():
                    if summary[field] is not None:
                        self.logger.log_scalar(f"{prefix}/{tag}", float(summary[field]), step=step)

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()


# ------------------------------------------------------------------------------- pictures
def belief_rgb(belief: np.ndarray) -> np.ndarray:
    """(h, w, 3) uint8 picture of an occupancy-probability plane (free white, unknown grey, wall
    black), cropped to the map: the padding below and right of it is 1.0 (occupied), so keep the
    cells that are not plus one cell of frame, so that a known outer wall stays in the picture."""
    inside = np.argwhere(belief < 1.0)
    h, w = np.minimum(inside.max(axis=0) + 2, belief.shape) if len(inside) else belief.shape
    return np.repeat((255 * (1.0 - belief[:h, :w, None])).astype(np.uint8), 3, axis=2)


def last_episode_start(batch: TensorDictBase) -> int:
    """The index of the batch's first step of its last episode (a batch is ``[T]``)."""
    done = batch.get(("next", "done")).reshape(-1).numpy()
    return int(np.flatnonzero(done[:-1])[-1] + 1) if done[:-1].any() else 0


def driven_path(beliefs: np.ndarray, stops: np.ndarray) -> np.ndarray:
    """(N, 2) cells a robot drove through its (T, 2) decision positions ``stops``, given the
    (T, H, W) occupancy planes it saw at them: between two decisions, the shortest path over the
    cells known free at the first (the path the robot drove, up to ties between equally short
    paths; a team robot stopped mid-way is on a prefix of one). The batch holds no cells between."""
    from envs.planning import distance_field

    legs = [stops[:1]]
    for belief, here, there in zip(beliefs[:-1], stops[:-1].tolist(), stops[1:].tolist()):
        if here != there:
            try:
                legs.append(distance_field(belief == 0.0, tuple(here)).path_to(tuple(there))[1:])
            except ValueError:  # not over known-free cells (cannot happen in the task): straight
                legs.append(np.array([there]))
    return np.concatenate(legs)


def upscaled_with_paths(rgb: np.ndarray, paths, size: int, boxes=()) -> np.ndarray:
    """``rgb`` upscaled by an integer factor (nearest neighbour) to about ``size`` pixels, with
    each ``(cells, colour)`` of ``paths`` drawn as a line through its cells' centres and each
    ``(cell, colour)`` of ``boxes`` as a square outline around that cell."""
    from PIL import Image, ImageDraw

    h, w = rgb.shape[:2]
    scale = max(1, round(size / max(h, w)))
    picture = Image.fromarray(np.repeat(np.repeat(rgb, scale, axis=0), scale, axis=1))
    draw = ImageDraw.Draw(picture)
    for cells, colour in paths:
        if len(cells) > 1:
            centres = np.asarray(cells)[:, ::-1] * scale + scale // 2  # (x, y) pixel of each cell's centre
            draw.line(centres.ravel().tolist(), fill=tuple(int(v) for v in colour), width=max(2, scale // 3))
    for (r, c), colour in boxes:
        draw.rectangle([c * scale - 1, r * scale - 1, (c + 1) * scale, (r + 1) * scale],
                       outline=tuple(int(v) for v in colour), width=max(1, scale // 4))
    return np.asarray(picture)
