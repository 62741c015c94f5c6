"""Shared-parameter team training: the candidate-pointer policy on the
PettingZoo team env through torchrl, a short run, and the mr-learned method."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type as set_exploration_type

from envs import find_maps, load_map
from kit import write_training_maps
from lags_rl.checkpoint import load_checkpoint
from lags_rl.config import ConfigError, load_config
from lags_rl.methods import EpisodeSettings, make_method
from lags_rl.team_env import GROUP, make_team_env, team_key
from lags_rl.learner import build_learner, update
from lags_rl.train import train


@pytest.fixture()
def team_config(tmp_path):
    return load_config(None, [
        f"maps=[{write_training_maps(tmp_path)}]", "env.robots=2", "env.image_size=[40, 40]", "env.max_steps=12",
        "env.sensor_radius=6", "env.sensor_beams=120", "env.candidate_source=frontier", "env.max_candidates=6",
        "model.kind=candidate", "model.hidden=32", "collector.frames_per_batch=8", "collector.workers=2",
        "optim.total_frames=32", f"logger.log_dir={tmp_path / 'runs'}", "logger.run_name=team", "logger.eval_every=0",
        "logger.image_every=2", "logger.checkpoint_every=2",
    ])


def rollout(config, learner, steps=24, seed=0):
    env = make_team_env(config.maps[0], config, seed=seed)
    with torch.no_grad():
        return env.rollout(steps, learner.agent.get_policy_operator(), break_when_any_done=False)


def test_team_configs_need_the_candidate_model_and_may_evaluate_periodically(tmp_path):
    with pytest.raises(ConfigError, match="model.kind"):
        load_config(None, ["env.robots=2", "logger.eval_every=0"])
    assert load_config(None, ["env.robots=2", "model.kind=candidate"]).logger.eval_every == 200
    config = load_config("configs/multi_robot.yaml")
    assert config.env.robots == 2 and config.model.kind == "candidate" and config.logger.eval_every == 0


def test_the_policy_never_takes_a_masked_action(team_config):
    learner = build_learner(team_config)  # random weights
    batch = rollout(team_config, learner, steps=40)
    action, mask = batch.get(team_key("action")), batch.get(team_key("action_mask"))
    assert action.shape == (40, 2) and mask.shape == (40, 2, 6 + 2)
    assert mask.gather(-1, action.unsqueeze(-1)).all()
    assert batch.get(("next", "done")).any()  # the rollout crossed an episode boundary (reset included)
    assert torch.isfinite(batch.get(team_key("action_log_prob"))).all()


def test_the_loss_decreases_on_a_fixed_batch(team_config):
    team_config.optim.lr = 3e-3
    team_config.optim.total_frames = 100_000
    learner = build_learner(team_config)
    batch = rollout(team_config, learner)
    first_batch = batch.clone()
    first = update(learner, first_batch, max_grad_norm=40.0)
    value, target = (first_batch.get(team_key(k)).double().numpy().ravel() for k in ("state_value", "value_target"))
    assert first["explained_variance"] == pytest.approx(1 - np.var(target - value) / np.var(target), rel=1e-3)
    # 20 steps, not more: on one fixed batch the policy-gradient term of a categorical is unbounded
    # below (the log-probabilities of negative-advantage actions go to -inf), and after ~40 steps
    # at this learning rate it drags the shared trunk, and the critic with it, away
    for _ in range(20):
        last = update(learner, batch.clone(), max_grad_norm=40.0)
    assert last["loss_critic"] < 0.7 * first["loss_critic"]
    assert last["explained_variance"] > first["explained_variance"]  # the critic fits the batch's targets better
    assert last["loss_objective"] < first["loss_objective"]
    assert np.isfinite(last["loss_objective"]) and last["grad_norm"] > 0 and last["entropy"] > 0


def test_the_same_weights_run_on_two_image_sizes(team_config, tmp_path):
    learner = build_learner(team_config)
    policy = learner.agent.get_policy_operator()
    for size in ([40, 40], [24, 64]):
        team_config.env.image_size = tuple(size)
        env = make_team_env(team_config.maps[0], team_config, seed=1)
        with torch.no_grad():
            td = policy(env.reset())
        assert td.get(team_key("observation", "image")).shape[-2:] == tuple(size)
        assert td.get(team_key("logits")).shape == (2, 8)
        assert td.get(team_key("action_mask")).gather(-1, td.get(team_key("action")).unsqueeze(-1)).all()


def test_team_training_writes_events_and_checkpoints_resumes_and_evaluates(team_config, tmp_path):
    result = train(team_config, progress=False)
    assert result["status"] == "finished" and result["frames"] >= 32 and result["updates"] >= 4
    run_dir = tmp_path / "runs" / "team"
    events = list(run_dir.rglob("events.out.tfevents*"))
    assert events
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = EventAccumulator(str(events[0].parent)).Reload().Tags()["scalars"]
    assert {"train/loss_objective", "train/loss_critic", "train/loss_entropy", "policy/stop_rate"} <= set(tags)
    assert {"episode/team_return", "episode/makespan", "episode/total_path", "episode/explored_rate"} <= set(tags)
    state = load_checkpoint(run_dir / "checkpoint.pt")
    assert state["counters"] == {k: result[k] for k in ("updates", "frames", "episodes")}
    assert state["config"]["model"]["kind"] == "candidate"
    team_config.optim.total_frames = 64
    resumed = train(team_config, resume=str(run_dir / "checkpoint.pt"), progress=False)
    assert resumed["frames"] >= 64 and resumed["updates"] > result["updates"]

    method = make_method("mr-learned", checkpoint=str(run_dir / "checkpoint.pt"))
    assert method.team
    grid_map = load_map(find_maps(team_config.maps)[0])
    settings = EpisodeSettings(sensor_radius=6, sensor_beams=120, max_steps=30)
    result = method.run(grid_map, [(5, 5), (5, 20)], settings, np.random.default_rng(0))
    assert result.robots == 2 and result.steps >= 1 and len(result.robot_path_lengths) == 2
    assert result.stop_reason in ("terminal", "no_candidates", "max_steps")
    assert result.makespan is not None and result.makespan <= result.path_length + 1e-9
    again = method.run(grid_map, [(5, 5), (5, 20)], settings, np.random.default_rng(0))
    assert again.path_length == result.path_length and again.steps == result.steps  # deterministic
    single = method.run(grid_map, [(5, 5)], settings, np.random.default_rng(0))  # a team policy alone
    assert single.robots == 1 and single.steps >= 1


@pytest.mark.parametrize("learned_stop", [True, False])
def test_mr_learned_can_ignore_the_learned_stop(team_config, tmp_path, learned_stop):
    """A team policy that always stops ends at once; with learned_stop=false the robots explore on."""
    from lags_rl.models import CandidateHead
    from lags_rl.learner import save

    learner = build_learner(team_config)
    scorer = next(m for m in learner.agent.modules() if isinstance(m, CandidateHead))
    with torch.no_grad():
        scorer.extra.weight.zero_()
        scorer.extra.bias[0].fill_(50.0)  # stop outscores every candidate
    path = tmp_path / "always_stop.pt"
    save(path, learner, team_config, {"updates": 1, "frames": 8, "episodes": 0})
    grid_map = load_map(find_maps(team_config.maps)[0])
    settings = EpisodeSettings(sensor_radius=6, sensor_beams=120, max_steps=30)
    method = make_method("mr-learned", checkpoint=str(path), learned_stop=learned_stop)
    result = method.run(grid_map, [(5, 5), (5, 20)], settings, np.random.default_rng(0))
    if learned_stop:
        assert result.stop_reason == "terminal" and result.steps == 1 and result.path_length == 0
    else:
        assert result.stop_reason != "terminal" and result.steps > 1 and result.explored_rate > 0.9


def test_the_shipped_team_checkpoint_loads_and_explores():
    from kit import TEST_MAPS_DIR

    method = make_method("mr-learned")  # checkpoints/multi_robot_team.pt
    grid_map = load_map(TEST_MAPS_DIR / "gen_60x80_s1_0.png")
    from envs.task import team_starts

    starts = team_starts(grid_map, 2, np.random.default_rng(0))
    result = method.run(grid_map, starts, EpisodeSettings(max_steps=6), np.random.default_rng(0))
    assert result.robots == 2 and result.steps >= 1 and result.explored_rate > 0.1


@pytest.mark.parametrize("team_sizes", [[], [2, 3]])
def test_periodic_team_evaluation_equals_the_evaluate_command(team_config, tmp_path, team_sizes):
    """A team run's eval/ curves are summary_by_robots.csv of ``python -m lags_rl.evaluate
    --methods nf,pointer --robots 2`` for the same weights: same starts, same random numbers. A
    run on several team sizes is evaluated at each, under eval/<N>_robots/."""
    import csv

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from lags_rl.evaluate import main

    maps = team_config.maps[0]
    team_config.logger.eval_maps = [maps]
    team_config.logger.eval_every = 4  # the last of the 4 updates, whose weights the final checkpoint holds
    team_config.seed = 3
    team_config.collector.team_sizes = team_sizes
    result = train(team_config, progress=False)
    assert result["updates"] == 4
    events = EventAccumulator(str(tmp_path / "runs" / "team"))
    events.Reload()
    logged = {tag: events.Scalars(tag)[-1].value for tag in events.Tags()["scalars"] if tag.startswith("eval/")}
    sizes = team_sizes or [2]
    roots = {n: "eval" if len(sizes) == 1 else f"eval/{n}_robots" for n in sizes}
    for root in roots.values():
        assert f"{root}/makespan" in logged and f"{root}/explored_rate" in logged
    out = tmp_path / "evaluation"
    assert main(["--methods", "nf,pointer", "--checkpoint", f"pointer={result['checkpoint']}", "--maps", maps,
                 "--robots", ",".join(map(str, sizes)), "--episodes", "2", "--seed", "3", "--sensor-radius", "6",
                 "--sensor-beams", "120", "--out", str(out), "--quiet", "--workers", "1", "--no-figures"]) == 0
    for n, root in roots.items():
        with open(out / "summary_by_robots.csv") as fh:
            rows = [r for r in csv.DictReader(fh) if r["method"] == "pointer" and r["robots"] == str(n)]
        assert rows
        for row in rows:
            for column, tag in (("makespan", "makespan"), ("explored_rate", "explored_rate"),
                                ("path_length", "path_length"), ("reached_95", "reached_95"),
                                ("makespan_to_95", "makespan_to_95"), ("ratio_to_nf_95", "makespan_to_95_vs_nf")):
                if row[column] == "":
                    assert f"{root}/{row['size']}/{tag}" not in logged
                    continue
                assert logged[f"{root}/{row['size']}/{tag}"] == pytest.approx(float(row[column]), abs=1e-4), column
        if len(rows) == 1:  # one map size: all = that size
            assert logged[f"{root}/makespan"] == pytest.approx(float(rows[0]["makespan"]), abs=1e-4)


@pytest.mark.parametrize("robots", [1, 2, 4, 8])
def test_a_network_built_for_two_robots_runs_with_any_team_size(team_config, tmp_path, robots):
    """The team size is not a network setting: a checkpoint of a 2-robot run evaluates with 1, 2,
    4 and 8 robots, and at every size each robot's action is the network applied to that robot's
    observation alone (the robot dimension is a batch dimension, parameters shared)."""
    from envs.task import team_starts
    from lags_rl.learner import save

    learner = build_learner(team_config)
    path = tmp_path / "two_robots.pt"
    save(path, learner, team_config, {"updates": 1, "frames": 8, "episodes": 0})
    grid_map = load_map(find_maps(team_config.maps)[0])
    settings = EpisodeSettings(sensor_radius=6, sensor_beams=120, max_steps=8)
    starts = team_starts(grid_map, robots, np.random.default_rng(robots))
    result = make_method("mr-learned", checkpoint=str(path)).run(grid_map, starts, settings, np.random.default_rng(0))
    assert result.robots == robots and len(result.robot_path_lengths) == robots and result.steps >= 1

    config = load_config(None, [f"maps=[{team_config.maps[0]}]", f"env.robots={robots}", "env.image_size=[40, 40]",
                                "env.sensor_radius=6", "env.sensor_beams=120", "env.candidate_source=frontier",
                                "env.max_candidates=6", "model.kind=candidate", "model.hidden=32", "logger.eval_every=0"])
    policy = learner.agent.get_policy_operator()
    with torch.no_grad():
        td = make_team_env(config.maps[0], config, seed=0).reset()
        assert td.get(team_key("observation", "image")).shape[-3] == 5 and td.get(team_key("action_mask")).shape[-1] == 8
        logits = policy(td.clone()).get(team_key("logits"))
        assert logits.shape == (robots, 8)
        for i in range(robots):
            alone = TensorDict({GROUP: td.get(GROUP)[i : i + 1].clone()}, batch_size=[])
            mine = policy(alone).get(team_key("logits"))
            assert torch.allclose(mine[0], logits[i], atol=1e-6)


@pytest.mark.parametrize("robots", [1, 3])
def test_the_group_env_has_the_team_layout_at_every_size_and_valid_specs(team_config, robots):
    """One robot is a team of one: 5 image planes (the teammate planes empty), the near-teammate
    flags (none), K + 2 mask slots ("continue" never valid alone); the specs hold what the env
    returns (torchrl's check_env_specs), and the one robot's first planes are the plain task's."""
    import dataclasses

    from torchrl.envs.utils import check_env_specs

    from envs.task import ExplorationTask

    config = dataclasses.replace(team_config, env=dataclasses.replace(team_config.env, robots=robots))
    env = make_team_env(config.maps[0], config, seed=0)
    check_env_specs(env)
    td = env.rollout(6, learner_policy(config), break_when_any_done=False)
    image = td.get(team_key("observation", "image"))
    mask = td.get(team_key("action_mask"))
    k = config.env.max_candidates
    assert image.shape[-4:-2] == (robots, 5) and mask.shape[-2:] == (robots, k + 2)
    if robots == 1:
        assert not image[..., 3:, :, :].any() and not mask[..., k + 1].any()
        assert not td.get(team_key("observation", "candidate_near_teammate")).any()
        filled = td.get(team_key("observation", "candidate_mask")).bool()
        mate_distance = td.get(team_key("observation", "candidate_teammate_distance"))
        assert torch.isinf(mate_distance[filled]).all() and (mate_distance[~filled] == 0).all()  # no teammate
        assert env.full_action_spec[team_key("action")].n == k + 1  # the single-robot task's actions
        # the plain task with the same seed: the group env's first episode is the seed's first
        task, rng = ExplorationTask(find_maps(config.maps), config.env), np.random.default_rng(0)
        obs = task.reset(rng)
        first = make_team_env(config.maps[0], config, seed=0).reset()
        assert torch.equal(first.get(team_key("observation", "image"))[0, :3], torch.from_numpy(obs["image"]))
        assert torch.equal(first.get(team_key("action_mask"))[0, : k + 1], torch.from_numpy(obs["action_mask"]).bool())


def learner_policy(config):
    return build_learner(config).agent.get_policy_operator()


def test_the_lags_group_env_replays_the_single_robot_envs_episodes_for_the_same_seed(team_config):
    """With model.kind=lags the group env of one robot gives the episodes of envs.ExplorationEnv
    for the same seed and actions: the first episode after construction and after set_seed is the
    seed's first (the stock PettingZooWrapper's would be its second), later ones follow the same
    generator. Compared step by step: image planes, candidate table, mask, reward, done."""
    import dataclasses

    from envs import ExplorationEnv

    config = dataclasses.replace(team_config, model=dataclasses.replace(team_config.model, kind="lags", hidden=8),
                                 env=dataclasses.replace(team_config.env, robots=1, candidate_source="bo"))
    from torchrl.envs.utils import check_env_specs

    k = config.env.max_candidates
    check_env_specs(make_team_env(config.maps[0], config, seed=0))  # with the root reward, is_init and LSTM states
    group = make_team_env(config.maps[0], config, seed=3)
    plain = ExplorationEnv(find_maps(config.maps), config.env, seed=3)
    choose = np.random.default_rng(0)

    def compare(a, b):
        assert torch.equal(a.get(team_key("observation", "image"))[0, :3], b.get("image"))
        for key in ("candidate_points", "candidate_mi", "candidate_distance", "candidate_clearance", "position"):
            assert torch.equal(a.get(team_key("observation", key))[0], b.get(key)), key
        assert torch.equal(a.get(team_key("action_mask"))[0, : k + 1], b.get("action_mask"))

    def episodes(n):
        for _ in range(n):
            a, b = group.reset(), plain.reset()
            compare(a, b)
            for _ in range(config.env.max_steps + 1):
                valid = np.flatnonzero(b.get("action_mask").numpy()[:k])
                action = int(choose.choice(valid)) if len(valid) and choose.random() > 0.05 else k
                a.set(team_key("action"), torch.tensor([action]))
                b.set("action", torch.tensor(action))
                a, b = group.step(a), plain.step(b)
                assert torch.equal(a.get(("next", "reward")), b.get(("next", "reward")))
                assert torch.equal(a.get(("next", "done")), b.get(("next", "done")))
                if b.get(("next", "done")).any():
                    break
                a, b = a.get("next"), b.get("next")
                compare(a, b)

    episodes(2)
    group.set_seed(11)
    plain.set_seed(11)
    episodes(1)
    # the candidate pointer's env (model.kind=candidate) starts at the seed's first episode too
    other = make_team_env(config.maps[0], dataclasses.replace(config, model=team_config.model), seed=3).reset()
    first = ExplorationEnv(find_maps(config.maps), config.env, seed=3).reset()
    assert torch.equal(other.get(team_key("observation", "candidate_points"))[0], first.get("candidate_points"))


@pytest.mark.parametrize("robots", [1, 3])
def test_the_group_wrapper_returns_what_torchrls_pettingzoo_wrapper_returns(team_config, robots):
    """RobotGroupWrapper fills the group's tensors from stacked arrays; torchrl's PettingZooWrapper
    (the reference) encodes robot by robot: on the same seed and actions, through resets, every
    tensor of every reset and step is equal, and so is the action spec's mask (both first reset
    with the seed: the stock wrapper's first episode would otherwise be the seed's second)."""
    import dataclasses

    from torchrl.envs import PettingZooWrapper

    from envs.multi_robot import MultiRobotExplorationEnv
    from lags_rl.team_env import RobotGroupWrapper

    config = dataclasses.replace(team_config, env=dataclasses.replace(team_config.env, robots=robots))
    envs = [wrapper(env=MultiRobotExplorationEnv(config.maps[0], config.env), use_mask=False,
                    categorical_actions=True, return_state=False, seed=5)
            for wrapper in (PettingZooWrapper, RobotGroupWrapper)]
    rng = np.random.default_rng(0)
    outputs = [env.reset(seed=5) for env in envs]
    resets = 0
    for _ in range(40):
        assert set(outputs[0].keys(True, True)) == set(outputs[1].keys(True, True))
        for key in outputs[0].keys(True, True):
            assert torch.equal(outputs[0].get(key), outputs[1].get(key)), key
        assert torch.equal(envs[0].full_action_spec[team_key("action")].mask,
                           envs[1].full_action_spec[team_key("action")].mask)
        if outputs[0].get("done", torch.zeros(1, dtype=torch.bool)).any():
            outputs, resets = [env.reset() for env in envs], resets + 1
            continue
        mask = outputs[0].get(team_key("action_mask")).numpy()
        action = torch.tensor([rng.choice(np.flatnonzero(row[:-1]) if row[:-1].any() else np.flatnonzero(row))
                               for row in mask])
        outputs = [env.step(outputs[i].clone().set(team_key("action"), action)).get("next")
                   for i, env in enumerate(envs)]
    assert resets >= 1  # episodes of 12 decisions: the loop crosses resets


def test_the_group_wrappers_steps_share_no_tensor_with_each_other_or_its_cached_zero_output(team_config):
    """Each step's output holds tensors of its own: a later step, or a write into an earlier
    output, changes neither the earlier output nor the zeros the wrapper builds its outputs from."""
    from envs.multi_robot import MultiRobotExplorationEnv
    from lags_rl.team_env import RobotGroupWrapper

    env = RobotGroupWrapper(env=MultiRobotExplorationEnv(team_config.maps[0], team_config.env), use_mask=False,
                            categorical_actions=True, return_state=False, seed=5)
    zero = env.cached_step_output_zero.clone()
    k, rng = team_config.env.max_candidates, np.random.default_rng(0)

    def step(td):
        mask = td.get(team_key("action_mask")).numpy()
        action = torch.tensor([rng.choice(np.flatnonzero(row[:k])) if row[:k].any() else k for row in mask])
        return env.step(td.clone().set(team_key("action"), action)).get("next")

    td = env.reset()
    outputs = []
    for _ in range(3):  # candidates only: no stop, so the episode goes on
        outputs.append(step(td))
        td = outputs[-1]
        assert not td.get("done").any()
    seen = {}
    for i, out in enumerate(outputs):
        for key, value in out.items(True, True):
            pointer = value.untyped_storage().data_ptr()
            assert pointer not in seen, f"step {i}'s {key} shares storage with {seen[pointer]}"
            seen[pointer] = (i, key)
    first, last = outputs[0].clone(), outputs[-1].clone()
    for out in outputs:
        for value in out.values(True, True):
            value.fill_(1) if value.dtype == torch.bool else value.add_(7)
    later = step(last)
    assert all(torch.equal(env.cached_step_output_zero.get(key), zero.get(key)) for key in zero.keys(True, True))
    assert not torch.equal(later.get(team_key("observation", "image")), first.get(team_key("observation", "image")) + 7)


def test_a_turn_ordered_team_trains_on_policy_never_shares_a_fresh_target_and_evaluates(team_config, tmp_path):
    """model.turn_order: in the collected decisions no robot drives to within env.teammate_radius
    of a target a robot before it (in the rotating order) has just chosen, unless that left it no
    candidate; the loss scores the stored actions as the actor sampled them (log-ratio 0 on the
    first, on-policy update); the checkpoint evaluates with mr-learned."""
    import dataclasses

    config = dataclasses.replace(
        team_config, model=dataclasses.replace(team_config.model, turn_order=True),
        env=dataclasses.replace(team_config.env, robots=3, teammate_radius=3.0),
        collector=dataclasses.replace(team_config.collector, workers=1, frames_per_batch=24),
        optim=dataclasses.replace(team_config.optim, total_frames=48))
    learner = build_learner(config)
    batch = rollout(config, learner, steps=24)
    k, radius = config.env.max_candidates, config.env.teammate_radius
    actions = batch.get(team_key("action"))
    points = batch.get(team_key("observation", "candidate_points"))
    masks = batch.get(team_key("action_mask"))
    steps = batch.get("step_count")[..., 0]
    fresh = 0
    for t in range(len(actions)):
        order = [(int(steps[t]) + turn) % 3 for turn in range(3)]
        chosen = []
        for robot in order:
            a = int(actions[t, robot])
            if a < k:
                target = points[t, robot, a]
                clash = [c for c in chosen if (target - c).abs().max() <= radius]
                if clash:  # only when every candidate it had was near an earlier target
                    assert all(any((points[t, robot, j] - c).abs().max() <= radius for c in chosen)
                               for j in range(k) if masks[t, robot, j])
                chosen.append(target)
                fresh += 1
    assert fresh > len(actions)  # robots did choose targets
    stats = update(learner, batch, config.loss.max_grad_norm)
    assert abs(stats["log_ratio"]) < 1e-5
    run = dataclasses.replace(config, logger=dataclasses.replace(config.logger, run_name="turns"))
    assert train(run, progress=False)["status"] == "finished"
    method = make_method("mr-learned", checkpoint=str(tmp_path / "runs" / "turns" / "checkpoint.pt"))
    grid_map = load_map(find_maps(config.maps)[0])
    settings = EpisodeSettings(sensor_radius=6, sensor_beams=120, max_steps=30)
    result = method.run(grid_map, [(5, 5), (5, 20), (12, 10)], settings, np.random.default_rng(0))
    assert result.robots == 3 and result.steps >= 1


def test_the_centralised_critic_is_one_value_for_the_team_at_any_size(team_config, tmp_path):
    """model.centralised_critic: every robot of a decision gets the same value, the same whatever
    the robots' order, from one set of weights at 1, 2 and 4 robots; a team run with the team
    reward, the turns and this critic trains, resumes and names the critic when a resume changes it."""
    import dataclasses

    from lags_rl.checkpoint import CheckpointError
    from lags_rl.models import TeamValue

    model = dataclasses.replace(team_config.model, centralised_critic=True, privileged_critic=True, turn_order=True)
    config = dataclasses.replace(team_config, model=model, env=dataclasses.replace(team_config.env, reward="team"))
    learner = build_learner(config)
    critic = learner.agent.get_value_operator()
    head = next(m for m in learner.agent.modules() if isinstance(m, TeamValue))
    for robots in (1, 2, 4):
        sized = dataclasses.replace(config, env=dataclasses.replace(config.env, robots=robots))
        with torch.no_grad():
            td = critic(make_team_env(sized.maps[0], sized, seed=robots).reset())
        value = td.get(team_key("state_value"))
        assert value.shape == (robots, 1) and torch.allclose(value, value[:1].expand_as(value))
        if robots > 1:  # the team's value whatever the robots' order
            with torch.no_grad():
                again = head(td.get(team_key("embedding")).flip(0), td.get(team_key("observation", "explored_rate")))
            assert torch.allclose(again, value, atol=1e-6)
    result = train(config, progress=False)
    assert result["status"] == "finished"
    checkpoint = tmp_path / "runs" / "team" / "checkpoint.pt"
    plain = dataclasses.replace(config, model=dataclasses.replace(model, centralised_critic=False),
                                optim=dataclasses.replace(config.optim, total_frames=64))
    with pytest.raises(CheckpointError, match="model.centralised_critic=False"):
        train(plain, resume=str(checkpoint), progress=False)


def test_a_team_run_starts_from_a_single_robot_pointer(team_config, tmp_path):
    """model.init_from: a team with a centralised critic starts from a one-robot pointer's
    checkpoint: the same actor weights (the same logits on a team observation), its own fresh
    critic; a network whose actor does not fit, or a missing file, is one line."""
    import dataclasses

    from lags_rl.checkpoint import CheckpointError
    from lags_rl.learner import save

    solo = dataclasses.replace(team_config, env=dataclasses.replace(team_config.env, robots=1),
                               model=dataclasses.replace(team_config.model, privileged_critic=True))
    source = build_learner(solo)
    path = tmp_path / "solo.pt"
    save(path, source, solo, {"updates": 1, "frames": 8, "episodes": 0})
    team = dataclasses.replace(team_config, model=dataclasses.replace(
        team_config.model, privileged_critic=True, centralised_critic=True, turn_order=True, init_from=str(path)))
    learner = build_learner(team)
    td = make_team_env(team.maps[0], team, seed=0).reset()
    with torch.no_grad():
        ours = learner.agent.get_policy_operator().module[0](td.clone()).get(team_key("embedding"))
        theirs = source.agent.get_policy_operator().module[0](td.clone()).get(team_key("embedding"))
    assert torch.equal(ours, theirs)
    for a, b in zip(learner.agent.get_policy_operator().parameters(), source.agent.get_policy_operator().parameters()):
        assert torch.equal(a, b)
    assert learner.counters["updates"] == 0
    wider = dataclasses.replace(team, model=dataclasses.replace(team.model, hidden=16))
    with pytest.raises(CheckpointError, match="its actor does not fit this network"):
        build_learner(wider)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        build_learner(dataclasses.replace(team, model=dataclasses.replace(team.model, init_from=str(tmp_path / "x.pt"))))


@pytest.mark.parametrize("checkpoint, steps, to_95, makespan, path", [
    ("multi_robot_team.pt", 22, 297.6934341759517, 488.49242404917493, 976.0386719675125),
    ("multi_robot_team_attention.pt", 24, 299.24978336205567, 423.1025971044414, 845.193000900063),
])
def test_a_shipped_turn_ordered_team_gives_its_published_episode(houseexpo_dir, tmp_path, checkpoint, steps, to_95,
                                                                 makespan, path):
    """checkpoints/multi_robot_team.pt and multi_robot_team_attention.pt (docs/methods/multi_robot.md)
    replay episode 0 of their published 2-robot evaluations on one HouseExpo 95x95 map exactly: the
    same starts, decisions and makespans (3 episodes per map, CRN, seed 0)."""
    import json

    from lags_rl.evaluate import main

    out = tmp_path / "replay"
    assert main(["--maps", str(houseexpo_dir / "95x95" / "0a1b29dba355df2ab02630133187bfab.png"), "--robots", "2",
                 "--episodes", "1", "--seed", "0", "--common-random-numbers", "--methods",
                 f"pointer:checkpoint=checkpoints/{checkpoint}:learned_stop=false", "--workers", "1",
                 "--quiet", "--no-figures", "--out", str(out)]) == 0
    row = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert row["starts"] == [[82, 8], [87, 8]] and row["steps"] == steps and row["stop_reason"] == "no_candidates"
    assert row["makespan_to_95"] == pytest.approx(to_95, abs=1e-9)
    assert row["makespan"] == pytest.approx(makespan, abs=1e-9)
    assert row["path_length"] == pytest.approx(path, abs=1e-9)


def test_a_team_with_candidate_attention_acts_within_its_masks_and_a_resume_keeps_the_setting(team_config, tmp_path):
    """model.candidate_attention with turns: every robot's sampled action is valid under its mask
    (the attention reads the env's mask; the empty slots are no one's keys), and a resume that drops
    the attention is one line naming the setting."""
    import dataclasses

    from lags_rl.checkpoint import CheckpointError
    from lags_rl.learner import resume_state, save

    config = dataclasses.replace(team_config, model=dataclasses.replace(team_config.model, candidate_attention=1,
                                                                        turn_order=True))
    learner = build_learner(config)
    data = rollout(config, learner)
    action, mask = data.get(team_key("action")), data.get(team_key("action_mask"))
    assert action.shape == (24, 2) and mask.gather(-1, action.unsqueeze(-1)).all()
    assert torch.isfinite(data.get(team_key("logits"))[mask]).all()
    path = tmp_path / "attention.pt"
    save(path, learner, config, {"updates": 1, "frames": 24, "episodes": 0})
    plain = dataclasses.replace(config, model=dataclasses.replace(config.model, candidate_attention=0))
    with pytest.raises(CheckpointError, match="model.candidate_attention=0 .the checkpoint has 1."):
        resume_state(path, plain)


@pytest.mark.parametrize("robots", [1, 2])
def test_the_teammate_distance_input_starts_unread_and_then_reads_the_teammates(team_config, tmp_path, robots):
    """model.teammate_distance from a checkpoint without it (init_from): on the env's observations
    the logits are the file's (the new input starts with zero weights). Once that weight is not
    zero the logits move when the teammates' distances do, and the file's network, which does not
    read them, does not move; a robot alone reads no teammate (inf: the feature is 0), so its
    logits stay the file's. A resume without the setting is one line naming it."""
    import dataclasses

    from lags_rl.checkpoint import CheckpointError
    from lags_rl.learner import resume_state, save
    from lags_rl.models import CandidateHead

    config = dataclasses.replace(team_config, env=dataclasses.replace(team_config.env, robots=robots),
                                 model=dataclasses.replace(team_config.model, turn_order=robots > 1))
    source = build_learner(config)
    path = tmp_path / "source.pt"
    save(path, source, config, {"updates": 1, "frames": 8, "episodes": 0})
    reading = dataclasses.replace(config, model=dataclasses.replace(config.model, teammate_distance=True,
                                                                    init_from=str(path)))
    learner = build_learner(reading)
    data = rollout(config, source, steps=10).exclude("next")
    distance = data.get(team_key("observation", "candidate_teammate_distance"))
    filled = data.get(team_key("observation", "candidate_mask")).bool()
    assert torch.isfinite(distance[filled]).all() if robots > 1 else torch.isinf(distance[filled]).all()
    assert (distance[~filled] == 0).all()

    def logits(which, td):
        td = td.exclude(team_key("logits"), team_key("embedding"))
        with torch.no_grad():
            return which.agent.get_policy_operator()(td).get(team_key("logits"))

    assert torch.equal(logits(learner, data), logits(source, data))
    head = next(m for m in learner.agent.modules() if isinstance(m, CandidateHead))
    with torch.no_grad():
        head.phi[0].weight[:, -1] = 1.0
    nearer = data.clone()
    nearer.set(team_key("observation", "candidate_teammate_distance"), distance * 0.5)
    assert torch.equal(logits(source, nearer), logits(source, data))
    k = config.env.max_candidates
    moved = (logits(learner, nearer) != logits(learner, data))[..., :k] & filled
    unlike_the_file = (logits(learner, data) != logits(source, data))[..., :k] & filled  # empty slots: masked
    assert (moved.any() and unlike_the_file.any()) if robots > 1 else not (moved.any() or unlike_the_file.any())
    save(tmp_path / "reading.pt", learner, reading, {"updates": 1, "frames": 8, "episodes": 0})
    with pytest.raises(CheckpointError, match="model.teammate_distance=False .the checkpoint has True."):
        resume_state(tmp_path / "reading.pt", config)
    with pytest.raises(ConfigError, match="model.teammate_distance: needs model.kind=candidate"):
        load_config(None, ["model.teammate_distance=true"])


@pytest.mark.parametrize("robots", [1, 2])
def test_the_advantages_from_one_critic_call_are_those_of_torchrls_two_calls(team_config, robots):
    """OneCallGAE reads the critic once, on the batch and on the next observations of truncated
    steps and of each row's last step: the values and advantages must be those of torchrl's GAE,
    which reads every step's observation and every next one, across truncations and stops, for
    a [T] batch and a [rows, T] one."""
    from torchrl.objectives.value import GAE

    from lags_rl.loss import OneCallGAE, group_keys

    team_config.env.robots, team_config.loss.normalize_advantage = robots, "none"
    team_config.model.stop_bias = -2.0  # sampled stops end some episodes, env.max_steps=12 truncates others
    learner = build_learner(team_config)
    assert isinstance(learner.advantage, OneCallGAE)
    reference = GAE(gamma=0.9, lmbda=0.8, value_network=learner.agent.get_value_operator())
    one_call = OneCallGAE(learner.agent.get_value_operator(), gamma=0.9, lmbda=0.8)
    for estimator in (reference, one_call):
        estimator.set_keys(**group_keys(GROUP))
    rows = []
    for seed in (0, 1):
        env = make_team_env(team_config.maps[0], team_config, seed=seed)
        with torch.no_grad(), set_exploration_type(InteractionType.RANDOM):
            rows.append(env.rollout(40, learner.agent.get_policy_operator(), break_when_any_done=False))
    for batch in (*rows, torch.stack(rows, 0)):
        done, terminated = batch.get(("next", "done")), batch.get(("next", "terminated"))
        assert (done & ~terminated).any() and terminated.any()  # both kinds of episode end inside the batch
        expected, got = batch.clone(), batch.clone()
        with torch.no_grad():
            reference(expected)
            one_call(got)
        for key in ("state_value", "advantage", "value_target"):
            torch.testing.assert_close(got.get((GROUP, key)), expected.get((GROUP, key)), rtol=1e-5, atol=1e-6)
        read = ~terminated.reshape(*batch.shape, -1).any(-1)  # a stop's next value is never read
        torch.testing.assert_close(got.get(("next", GROUP, "state_value"))[read],
                                   expected.get(("next", GROUP, "state_value"))[read], rtol=1e-5, atol=1e-6)


# ------------------------------------------------------------------ several team sizes in one run
def test_workers_of_several_team_sizes_train_one_network(team_config):
    """collector.team_sizes=[1, 2]: worker 0 explores alone, worker 1 with a teammate; both
    deliver batches of their own size to the one learner, each action within its robot's mask,
    and the run trains and saves as any other."""
    from lags_rl.collect import make_collector, worker_configs

    team_config.collector.team_sizes = [1, 2]
    assert [c.env.robots for c in worker_configs(team_config, 3)] == [1, 2, 1]
    assert team_config.env.robots == 2  # the run's own config is left as it was
    team_config.optim.total_frames = 400  # room for both workers' batches
    learner = build_learner(team_config)
    collector = make_collector(team_config, learner.policy)
    seen = {}
    try:
        for batch in collector:
            action, mask = batch.get(team_key("action")), batch.get(team_key("action_mask"))
            assert mask.gather(-1, action.unsqueeze(-1)).all()
            seen[batch.get(GROUP).batch_size[-1]] = batch.get(team_key("observation", "image")).shape[-3]
            update(learner, batch, max_grad_norm=40.0)
            if len(seen) == 2:
                break
    finally:
        collector.shutdown()
    assert seen == {1: 5, 2: 5}  # one robot is a team of one: the same planes, the same network
    team_config.optim.total_frames = 32
    result = train(team_config, progress=False)
    assert result["status"] == "finished" and result["frames"] >= 32
    assert load_checkpoint(result["checkpoint"])["config"]["collector"]["team_sizes"] == [1, 2]


def test_a_run_on_several_team_sizes_logs_its_episodes_per_size(team_config):
    from lags_rl.monitor import RunLogger

    logged = []

    class Scalars:
        experiment = None

        def log_scalar(self, name, value, step):
            logged.append(name)

    episodes = {"makespan": torch.tensor([3.0, 4.0])}
    RunLogger(Scalars(), team_config).log_progress({"frames": 8, "updates": 1, "episodes": 2}, episodes)
    RunLogger(Scalars(), team_config).log_progress({"frames": 8, "updates": 1, "episodes": 2}, episodes, robots=4)
    assert logged.count("episode/makespan") == 2 and logged.count("episode/4_robots/makespan") == 2


def test_a_run_that_ends_at_rho_trains_and_is_evaluated_to_its_stop(team_config, tmp_path):
    """env.end_at_rho: the training episodes end when rho is passed; an evaluation of the
    checkpoint still drives on past rho (here with the stop ignored, to the end of the map)."""
    team_config.env.end_at_rho = True
    team_config.env.reward = "team"
    team_config.env.max_steps = 40
    team_config.collector.workers = 1
    learner = build_learner(team_config)
    batch = rollout(team_config, learner, steps=120)
    ended = batch.get(("next", "done")).reshape(-1)
    explored = batch.get(("next", *team_key("observation", "explored_rate")))[:, 0, 0]
    assert ended.any() and (explored[ended] > 0.95).all()  # every episode that ended passed rho
    assert (explored[~ended] <= 0.95).all()  # and none went on past it
    result = train(team_config, progress=False)
    assert load_checkpoint(result["checkpoint"])["config"]["env"]["end_at_rho"] is True
    method = make_method("pointer", checkpoint=result["checkpoint"], learned_stop=False)
    grid_map = load_map(find_maps(team_config.maps)[0])
    episode = method.run(grid_map, [(5, 5), (5, 20)], EpisodeSettings(sensor_radius=6, sensor_beams=120, max_steps=60),
                         np.random.default_rng(0))
    assert episode.stop_reason != "rho" and episode.path_length_to_95 is not None
    assert episode.path_length > episode.path_length_to_95  # it drove on past rho


@pytest.mark.parametrize("overrides, message", [
    (["collector.team_sizes=[0, 2]"], "collector.team_sizes: must be a list of robot counts 1-8"),
    (["collector.team_sizes=[2, 9]"], "collector.team_sizes: must be a list of robot counts 1-8"),
    (["collector.team_sizes=[2, 4]", "collector.workers=1"], r"collector.team_sizes: needs collector.workers >= 2"),
    (["collector.team_sizes=[2, 4]", "collector.sync=true"], "collector.team_sizes: must be one size with sync=true"),
    (["collector.team_sizes=[1, 2]", "model.kind=lags"], "model.kind: a team"),
    (["collector.team_sizes=[2, 4]", "teacher.rule=lags-fixed", "model.turn_order=true"],
     "teacher.rule: the teacher's aggregate holds team decisions of one size"),
])
def test_team_sizes_are_checked_when_read(team_config, overrides, message):
    base = ["env.robots=2", "model.kind=candidate", "collector.workers=2", "logger.eval_every=0"]
    with pytest.raises(ConfigError, match=message):
        load_config(None, base + overrides)
