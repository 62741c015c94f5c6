"""``python -m lags_rl.fit_gain --out checkpoints/gain_model.pt``: fit the learned gain
(:mod:`lags_rl.gain_model`) on the map stream.

Samples: along episodes of ``lags-fixed:omega=0`` on lattice candidates, with a share of random
choices so that the states are not only the rule's, on map-stream maps of ``--seed`` (default
4242; the evaluation sets use seeds 0-10), each decision gives up to ``--per-decision`` random
candidates with their belief patch, MI and true gain (the label, from the known map). Then
``--epochs`` of Adam on the squared error of the predicted true gain / G_max; the last tenth of
the samples (their own episodes) is held out and its R^2 stored beside the R^2 of the best straight
line in the MI alone. Every random choice flows from ``--seed``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Sequence

import numpy as np
import torch

from envs import BeamSensor
from envs.map_stream import MapStreamConfig, stream_map
from envs.task import ExplorationTask, TaskConfig

from .agent import select_action
from .config import LagsScoring
from .gain_model import GainModelInfo, GainNet, belief_patches, save_gain_model


def collect(seed: int, episodes: int, per_decision: int, random_share: float, radius: int,
            sensor: BeamSensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(patches uint8 (S, 2, P, P), MI (S,), true gain (S,)) from ``episodes`` stream episodes."""
    rng = np.random.default_rng(seed)
    scoring, max_gain = LagsScoring(), float(sensor.max_gain)
    stream = MapStreamConfig(share=1.0)
    patches, mis, gains = [], [], []
    for episode in range(episodes):
        grid_map = stream_map(stream, seed, (), episode)
        task = ExplorationTask([grid_map], TaskConfig(candidate_source="lattice", max_steps=300,
                                                      sensor_radius=sensor.radius, sensor_beams=sensor.beams))
        obs, done = task.reset(rng), False
        while not done and task.world.explored_rate <= 0.97:
            n = int(obs["candidate_mask"].sum())
            if n == 0:
                break
            take = rng.choice(n, size=min(n, per_decision), replace=False)
            belief = torch.from_numpy(obs["image"][0])  # full resolution: the image is this map's size
            points = torch.from_numpy(obs["candidate_points"][take])
            patches.append(belief_patches(belief, points, radius).to(torch.uint8))
            mis.append(torch.from_numpy(obs["candidate_mi"][take]))
            gains.append(torch.from_numpy(obs["candidate_true_gain"][take]))
            if rng.random() < random_share:
                action = int(rng.integers(n))
            else:
                action = select_action(obs, 0.0, False, max_gain, scoring)
            obs, _, terminated, truncated, _ = task.step(action, rng)
            done = terminated or truncated
    return torch.cat(patches), torch.cat(mis), torch.cat(gains)


def r2(pred: torch.Tensor, target: torch.Tensor) -> float:
    return float(1.0 - ((pred - target) ** 2).mean() / target.var())


def fit(patches, mi, gain, radius: int, epochs: int, seed: int, max_gain: float) -> tuple[GainNet, float, float]:
    """The fitted net, its held-out R^2, and the held-out R^2 of a straight line in the MI."""
    torch.manual_seed(seed)
    cut = int(0.9 * len(mi))
    x, y = mi / max_gain, gain / max_gain
    line = torch.linalg.lstsq(torch.stack([x[:cut], torch.ones(cut)], 1).double(), y[:cut, None].double()).solution
    mi_r2 = r2(x[cut:].double() * line[0, 0] + line[1, 0], y[cut:].double())
    net = GainNet(radius)
    optimiser = torch.optim.Adam(net.parameters(), 1e-3)
    generator = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        net.train()
        order = torch.randperm(cut, generator=generator)
        for lo in range(0, cut, 512):
            batch = order[lo:lo + 512]
            loss = ((net(patches[batch].float(), x[batch]) - y[batch]) ** 2).mean()
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
    net.eval()
    with torch.no_grad():
        pred = torch.cat([net(patches[lo:lo + 4096].float(), x[lo:lo + 4096]) for lo in range(cut, len(mi), 4096)])
    return net, r2(pred, y[cut:]), mi_r2


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m lags_rl.fit_gain", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="the gain model file to write")
    parser.add_argument("--episodes", type=int, default=1500, help="map-stream episodes to sample")
    parser.add_argument("--epochs", type=int, default=12)
    parser.add_argument("--seed", type=int, default=4242, help="the map stream's seed and every other draw")
    parser.add_argument("--per-decision", type=int, default=8, help="candidates sampled per decision")
    parser.add_argument("--random-share", type=float, default=0.3, help="share of random choices in the episodes")
    parser.add_argument("--sensor-radius", type=float, default=20.0)
    parser.add_argument("--sensor-beams", type=int, default=720)
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    args = parser.parse_args(argv)
    if os.path.exists(args.out) and not args.overwrite:
        parser.error(f"--out: {args.out} exists (pass --overwrite to replace it)")
    if args.episodes < 10 or args.epochs < 1 or args.per_decision < 1 or not 0.0 <= args.random_share <= 1.0:
        parser.error("--episodes >= 10, --epochs >= 1, --per-decision >= 1 and --random-share in [0, 1]")
    sensor = BeamSensor(args.sensor_radius, args.sensor_beams)
    radius = int(np.ceil(args.sensor_radius))
    tic = time.perf_counter()
    patches, mi, gain = collect(args.seed, args.episodes, args.per_decision, args.random_share, radius, sensor)
    collected = time.perf_counter() - tic
    net, holdout_r2, mi_r2 = fit(patches, mi, gain, radius, args.epochs, args.seed, float(sensor.max_gain))
    info = GainModelInfo(radius=radius, sensor_radius=args.sensor_radius, sensor_beams=args.sensor_beams, seed=args.seed,
                         episodes=args.episodes, samples=len(mi), holdout_r2=holdout_r2, mi_r2=mi_r2)
    save_gain_model(args.out, net, info)
    print(f"wrote {args.out}: {len(mi)} samples from {args.episodes} episodes ({collected:.0f} s), held-out R^2 "
          f"{holdout_r2:.3f} (a straight line in the MI: {mi_r2:.3f}), {time.perf_counter() - tic:.0f} s in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
