"""lags-rl simulator: maps, beam sensor, planning, the exploration world and its RL environments.

Public API::

    from envs import GridMap, ExplorationWorld, BeamSensor
    m = GridMap.from_png("maps/test/gen_60x80_s1_0.png")
    world = ExplorationWorld(m, start=(30, 40), sensor=BeamSensor(radius=20, beams=720))
    world.mi_gain(points); world.distances(); world.move_to((r, c)); world.frontiers()

The RL adapters (``ExplorationEnv`` for TorchRL, ``ExplorationGymEnv`` for Gymnasium,
``MultiRobotExplorationEnv`` for PettingZoo) load their library when first asked for; the
conformance checks for them, or for any other adapter, are ``envs.testing``.
"""

from .candidates import CandidateSet, FrontierSource, make_candidate_source, register_source, sample_candidates
from .maps import GridMap, MapError, find_maps, load_map
from .planning import DistanceField, FrontierClusters
from .sensor import FREE, OCCUPIED, UNKNOWN, BeamSensor
from .task import ExplorationTask, TaskConfig
from .world import BeliefMap, ExplorationWorld, Robot

__all__ = [
    "FREE",
    "OCCUPIED",
    "UNKNOWN",
    "BeamSensor",
    "BeliefMap",
    "CandidateSet",
    "DistanceField",
    "ExplorationEnv",
    "ExplorationGymEnv",
    "ExplorationTask",
    "ExplorationWorld",
    "FrontierClusters",
    "FrontierSource",
    "GridMap",
    "MapError",
    "MultiRobotExplorationEnv",
    "Robot",
    "TaskConfig",
    "find_maps",
    "load_map",
    "make_candidate_source",
    "register_source",
    "sample_candidates",
]


def __getattr__(name: str):
    # the RL adapters import torch / gymnasium / pettingzoo: load them only when asked for
    if name == "ExplorationEnv":
        from .torchrl_env import ExplorationEnv

        return ExplorationEnv
    if name == "ExplorationGymEnv":
        from .gym_env import ExplorationGymEnv

        return ExplorationGymEnv
    if name == "MultiRobotExplorationEnv":
        from .multi_robot import MultiRobotExplorationEnv

        return MultiRobotExplorationEnv
    raise AttributeError(f"module 'envs' has no attribute {name!r}")
