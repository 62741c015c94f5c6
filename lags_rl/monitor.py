"""What a training run writes to TensorBoard (``runs/<name>/``): one logger for every model kind
and team size.

Every update (``train/...``): each loss term, the total, the entropy and each head's
(``entropy_omega``, ``entropy_stop``; the candidate pointer has one head, ``entropy``), the policy
lag ``log_ratio`` (mean of log pi_current(a) - the stored log-prob, before the step), the learning
rate, the gradient norm, the critic's ``explained_variance`` of the batch's value targets,
frames/s (a frame is one decision of the team). ``policy/...``: with the (omega, stop) head the
omega distribution, the stop rate and the share of steps where omega mattered
(``omega_matters_rate``, the steps whose omega term ``loss.mask_omega`` keeps); with the
candidate pointer the share of robot decisions that chose stop, "continue" and a candidate.

Every finished episode (``episode/...``), for every model kind on the group env (one robot is a
team of one: its return is the team return, its path the total path): the team return (the sum
of the robots' returns), the mean robot return, the makespan (the team's elapsed time, info
``elapsed``), the total path of all robots, the explored rate at the end, whether every robot
stopped (``stopped``) and the team decisions (``steps``). A run on several team sizes
(``collector.team_sizes``) logs them per size, ``episode/<N>_robots/...``.

Every ``image_every`` updates: a picture of the batch's last belief with every robot's driven
path, its cell and its candidates or current target. Every ``eval_every`` updates: the
deterministic policy on the evaluation maps, computed as ``python -m lags_rl.evaluate`` computes
``summary_by_size.csv`` (path length to 95 % against nearest frontier from the same starts, a
ratio of sums), per map size (``eval/<HxW>/...``) and over all evaluation maps (``eval/...``);
with several team sizes, at each (``eval/<N>_robots/...``). Once: the config as text and hparams.
"""

from __future__ import annotations

import types
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from envs import find_maps, load_map
from envs.multi_robot import ROBOT_COLOURS

from .config import TrainConfig
from .dataclass_tree import dump_config, to_dict
from .evaluation import add_sizes, make_jobs, run_episode, summarise, summarise_pooled, summarise_team
from .methods import EpisodeSettings, LagsMethod, make_method
from .methods.team_learned import TeamPointer
from .team_env import GROUP, team_key

TERMINAL = 1  # envs.task.STOP_REASONS.index("terminal")

# summary_by_size.csv column -> TensorBoard tag under eval/ (and eval/<size>/)
EVAL_SCALARS = {
    "path_length": "path_length",
    "explored_rate": "explored_rate",
    "path_length_to_95": "path_length_to_95",
    "reached_95": "reached_95",
    "ratio_to_nf_95": "path_to_95_vs_nf",
}
# the team summary's column -> TensorBoard tag, for the candidate pointer (any team size)
TEAM_EVAL_SCALARS = {
    "makespan_to_95": "makespan_to_95",
    "makespan": "makespan",
    "path_length": "path_length",
    "explored_rate": "explored_rate",
    "reached_95": "reached_95",
    "ratio_to_nf_95": "makespan_to_95_vs_nf",
}


def episode_stats(batch: TensorDictBase) -> dict[str, torch.Tensor]:
    """Per finished episode of a batch ``[T]`` (or ``[workers, T]``): the ``episode/`` values of
    the module docstring, the team's on the group env."""
    done = batch.get(("next", "done")).reshape(-1)
    if not done.any():
        return {}
    nxt = batch.get("next")
    returns = nxt.get(team_key("episode_reward")).reshape(len(done), -1)[done].float()

    def info(name: str) -> torch.Tensor:  # a team value: every robot holds the same, take robot 0's
        return nxt.get(team_key("info", name)).reshape(len(done), -1)[done, 0].float()

    return {
        "team_return": returns.sum(-1),
        "robot_return": returns.mean(-1),
        "makespan": info("elapsed"),
        "total_path": info("path_length"),
        "explored_rate": info("explored_rate"),
        "stopped": (info("stop_reason") == TERMINAL).float(),
        "steps": nxt.get("step_count").reshape(len(done), -1)[done, 0].float(),
    }


class RunLogger:
    """Thin layer over torchrl's TensorboardLogger (its SummaryWriter for text and images)."""

    def __init__(self, logger, config: TrainConfig) -> None:
        self.logger = logger
        self.writer = logger.experiment
        self.config = config
        self._eval: dict[int, tuple[list, list, list]] | None = None  # per team size: evaluation maps, jobs, NF rows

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
        if GROUP in batch.keys():
            self._log_pointer_actions(batch, step)
        else:
            self._log_omega_stop(batch, step)
        mixed = len(self._team_sizes()) > 1  # a batch is one worker's: one team size
        self.log_progress(counters, episodes, robots=batch.get(GROUP).batch_size[-1] if mixed else None)

    def _log_omega_stop(self, batch: TensorDictBase, step: int) -> None:
        omega = batch.get(("action", "omega")).reshape(-1)
        stop = batch.get(("action", "stop")).reshape(-1)
        self.writer.add_histogram("policy/omega", omega, step)
        self.logger.log_scalar("policy/omega_mean", float(omega.mean()), step=step)
        self.logger.log_scalar("policy/stop_rate", float(stop.float().mean()), step=step)
        matters = batch.get(("next", "omega_matters"), None)
        if matters is not None:
            self.logger.log_scalar("policy/omega_matters_rate", float(matters.float().mean()), step=step)

    def _log_pointer_actions(self, batch: TensorDictBase, step: int) -> None:
        action = batch.get(team_key("action")).reshape(-1)
        k = self.config.env.max_candidates  # K candidates, then stop and (teams) continue
        self.logger.log_scalar("policy/stop_rate", float((action == k).float().mean()), step=step)
        self.logger.log_scalar("policy/continue_rate", float((action == k + 1).float().mean()), step=step)
        self.logger.log_scalar("policy/candidate_rate", float((action < k).float().mean()), step=step)

    def log_rollout_image(self, counters: dict[str, int], batch: TensorDictBase, size: int = 480) -> None:
        """A picture of the batch's last steps (one worker's ``[T]``): :meth:`_team_picture` on
        the group env, else :meth:`_robot_picture`."""
        if GROUP in batch.keys():
            picture = self._team_picture(batch, size)
            self.writer.add_image("rollout/team_belief_robots_targets", picture, counters["frames"], dataformats="HWC")
        else:
            picture = self._robot_picture(batch, size)
            self.writer.add_image("rollout/belief_path_candidates", picture, counters["frames"], dataformats="HWC")

    @staticmethod
    def _robot_picture(batch: TensorDictBase, size: int) -> np.ndarray:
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
        return upscaled_with_paths(rgb, [(driven, (220, 30, 30))], size)

    @staticmethod
    def _team_picture(batch: TensorDictBase, size: int) -> np.ndarray:
        """The batch's last shared belief (free white, unknown grey, wall black) cropped to the map,
        and in each robot's colour (:data:`envs.multi_robot.ROBOT_COLOURS`) the path it drove in
        the last episode (:func:`lags_rl.monitor.driven_path`), its cell, and a square around its
        current target; upscaled by an integer factor to about ``size`` pixels."""
        image = batch.get(team_key("observation", "image"))
        images = image.reshape(-1, *image.shape[-4:])  # (T, N, C, H, W): every robot sees the same belief
        first = last_episode_start(batch)
        robots = images.shape[1]
        positions = batch.get(team_key("observation", "position")).reshape(-1, robots, 2).numpy()[first:]
        f = _image_factor(positions, images.shape[-2:])
        positions = positions // f  # map cells -> image pixels (a map larger than the image is seen reduced)
        rgb = belief_rgb(images[-1, 0, 0].numpy(), at_least=tuple(positions.reshape(-1, 2).max(axis=0) + 1))
        colours = [ROBOT_COLOURS[i % len(ROBOT_COLOURS)] for i in range(robots)]
        paths = [(driven_path(images[first:, 0, 0].numpy(), positions[:, i]), colours[i]) for i in range(robots)]
        boxes = []
        if robots > 1:  # robot i's target is in a teammate's teammate_targets (robot 0's, or robot 1's for robot 0)
            mates = batch.get(team_key("observation", "teammate_targets")).reshape(-1, robots, robots - 1, 2)[-1].numpy()
            for i in range(robots):
                target = mates[1, 0] if i == 0 else mates[0, i - 1]
                if (target >= 0).all():
                    boxes.append((tuple(target // f), colours[i]))
        for (r, c), colour in zip(positions[-1], colours):
            rgb[r, c] = colour
        return upscaled_with_paths(rgb, paths, size, boxes)

    def log_progress(self, counters: dict[str, int], episodes: dict[str, torch.Tensor],
                     robots: int | None = None) -> None:
        """The counters, and every finished episode's values under ``episode/`` (with ``robots``,
        a run on several team sizes: ``episode/<robots>_robots/``)."""
        step = counters["frames"]
        self.logger.log_scalar("progress/updates", counters["updates"], step=step)
        self.logger.log_scalar("progress/episodes", counters["episodes"], step=step)
        prefix = f"episode/{robots}_robots" if robots is not None else "episode"
        for name, values in episodes.items():
            for value in values.tolist():
                self.logger.log_scalar(f"{prefix}/{name}", value, step=step)

    def log_evaluation(self, counters: dict[str, int], agent) -> None:
        """The deterministic policy on the evaluation maps, per map size (``eval/<HxW>/...``) and
        over all evaluation maps (``eval/...``), computed as ``python -m lags_rl.evaluate`` computes
        its summaries (same starts, same random numbers): ``--methods nf,<lags|gs|pointer> --robots
        <env.robots> --maps <eval_maps> --episodes <eval_episodes> --seed <seed>``; with one robot
        ``summary_by_size.csv`` (path length to 95 % against nearest frontier), with a team its
        rows of ``summary_by_robots.csv`` (makespan to 95 % against ``nf`` with as many robots).
        A run on several team sizes (``collector.team_sizes``) is evaluated at each, under
        ``eval/<N>_robots/...``."""
        if self._eval is None:  # the starts and the reference episodes, computed once
            self._eval = {robots: self._evaluation_plan(robots) for robots in self._team_sizes()}
        policy = agent.get_policy_operator()
        method = (TeamPointer.from_policy(policy, self.config) if self.config.model.kind == "candidate"
                  else LagsMethod.from_policy(policy, self.config))
        step = counters["frames"]
        for robots, (grid_maps, jobs, reference) in self._eval.items():
            by_name = {m.name: m for m in grid_maps}
            rows = reference + [run_episode(method, job, by_name[job.map_name], self._settings())["row"] for job in jobs]
            root = "eval" if len(self._eval) == 1 else f"eval/{robots}_robots"
            for prefix, summary in self._summaries(rows, grid_maps, root):
                for field, tag in (TEAM_EVAL_SCALARS if "robots" in summary else EVAL_SCALARS).items():
                    if summary[field] is not None:
                        self.logger.log_scalar(f"{prefix}/{tag}", float(summary[field]), step=step)

    def _team_sizes(self) -> list[int]:
        """The team sizes the run trains on: its workers' (``collector.team_sizes``), else ``env.robots``."""
        return sorted(set(self.config.collector.team_sizes)) or [self.config.env.robots]

    def _settings(self) -> EpisodeSettings:
        env = self.config.env
        return EpisodeSettings(sensor_radius=env.sensor_radius, sensor_beams=env.sensor_beams, rho=env.rho)

    def _labels(self) -> tuple[str, str]:
        """(reference method, learned method) of the run's evaluation."""
        if self.config.model.kind == "candidate":
            return "nf", "pointer"
        return "nf", "lags" if self.config.scoring.use_local else "gs"

    def _evaluation_plan(self, robots: int) -> tuple[list, list, list]:
        """The evaluation maps, the learned method's jobs and the reference's result rows, with
        ``robots`` robots."""
        reference, label = self._labels()
        maps = [(path, load_map(path)) for path in find_maps(self.config.logger.eval_maps)]
        jobs = make_jobs(maps, [reference, label], self.config.logger.eval_episodes, self.config.seed, robots=[robots])
        method, by_name = make_method(reference, robots=robots), {m.name: m for _, m in maps}
        rows = [run_episode(method, job, by_name[job.map_name], self._settings())["row"]
                for job in jobs if job.method == reference]
        return [m for _, m in maps], [job for job in jobs if job.method == label], rows

    def _summaries(self, rows: list[dict], grid_maps: list, root: str = "eval") -> list[tuple[str, dict]]:
        """(tag prefix, summary row) of the learned method: per map size and over all maps."""
        label = self._labels()[1]
        if "robots" in rows[0]:  # the team summary, keyed by size; "all": every map as one size
            everything = [types.SimpleNamespace(name=m.name, height=0, width=0) for m in grid_maps]
            pairs = [(f"{root}/{s['size']}", s) for s in summarise_team(rows, grid_maps)]
            pairs += [(root, s) for s in summarise_team(rows, everything)]
        else:
            rows = add_sizes(rows, grid_maps)
            pairs = [(f"{root}/{s['map']}", s) for s in summarise(rows, "size")]  # summarise keeps the group in "map"
            pairs += [(root, s) for s in summarise_pooled(rows)]
        return [(prefix, s) for prefix, s in pairs if s["method"] == label]

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()


# ------------------------------------------------------------------------------- pictures
def belief_rgb(belief: np.ndarray, at_least: tuple[int, int] = (0, 0)) -> np.ndarray:
    """(h, w, 3) uint8 picture of an occupancy-probability plane (free white, unknown grey, wall
    black), cropped to the map: the padding below and right of it is 1.0 (occupied), so keep the
    cells that are not plus one cell of frame, so that a known outer wall stays in the picture;
    and at least ``at_least`` rows and columns (the cells the robots stood on: on a map seen
    reduced, a block that holds a wall is a wall, so the crop alone can cut a robot off)."""
    inside = np.argwhere(belief < 1.0)
    h, w = np.minimum(inside.max(axis=0) + 2, belief.shape) if len(inside) else belief.shape
    h, w = (min(max(int(a), int(b)), n) for a, b, n in zip((h, w), at_least, belief.shape))
    return np.repeat((255 * (1.0 - belief[:h, :w, None])).astype(np.uint8), 3, axis=2)


def last_episode_start(batch: TensorDictBase) -> int:
    """The index of the batch's first step of its last episode (a batch is ``[T]``)."""
    done = batch.get(("next", "done")).reshape(-1).numpy()
    return int(np.flatnonzero(done[:-1])[-1] + 1) if done[:-1].any() else 0


def _image_factor(cells: np.ndarray, image_shape: tuple[int, int]) -> int:
    """The reduction from map cells to image pixels (:func:`envs.image.image_factor`) for cells
    ``(..., 2)`` the robots stood on: the batch does not hold the map's shape, so the smallest
    integer factor that puts every cell inside the image (1 when the map fits it, as on every map
    up to the image's size; on a larger map it can only be under the true factor if the robots
    never went near the far edges, and then the picture is drawn at that scale)."""
    cells = cells.reshape(-1, 2)
    return max(1, *(-(-(int(cells[:, axis].max()) + 1) // int(image_shape[axis])) for axis in (0, 1)))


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
