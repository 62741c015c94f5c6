"""The single-robot candidate-pointer policy: training it on one robot with the
metric's reward, the ``lags-pointer`` method (checked against a replay through the plain
:class:`envs.task.ExplorationTask`), its ``learned_stop=false`` option, and ``mr-pointer``, the
same weights driving every robot of a team."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from kit import two_rooms

from envs import GridMap, find_maps, load_map
from envs.task import ExplorationTask
from lags_rl.config import load_config
from lags_rl.methods import EpisodeSettings, make_method
from lags_rl.models import CandidateHead, RobotValue
from lags_rl.learner import build_learner, save
from lags_rl.train import train

SETTINGS = EpisodeSettings(sensor_radius=6, sensor_beams=120, max_steps=30)


@pytest.fixture()
def pointer_config(tmp_path):
    two_rooms(18, 13, door=4, name="rooms").to_png(tmp_path / "maps" / "rooms.png")  # 20x29
    return load_config(None, [
        f"maps=[{tmp_path / 'maps'}]", "env.image_size=[40, 40]", "env.max_steps=12", "env.sensor_radius=6",
        "env.sensor_beams=120", "env.max_candidates=6", "env.reward=path", "env.path_weight=0.05",
        "env.stop_failure_reward=-2.0", "model.kind=candidate", "model.hidden=32", "collector.frames_per_batch=16",
        "collector.workers=1", "optim.total_frames=48", "loss.gamma=1.0", f"logger.log_dir={tmp_path / 'runs'}",
        "logger.run_name=pointer", "logger.eval_every=0", "logger.image_every=2", "logger.checkpoint_every=2",
    ])


def trained(pointer_config, tmp_path):
    result = train(pointer_config, progress=False)
    assert result["status"] == "finished" and result["frames"] >= 48
    return str(tmp_path / "runs" / "pointer" / "checkpoint.pt")


def replay(checkpoint: str, grid_map: GridMap, start, settings: EpisodeSettings,
           image_size: tuple[int, int] | None = None) -> tuple[float, int, str]:
    """The episode of ``lags-pointer`` recomputed without torchrl's env: the plain task, seen as a
    team of one (two empty teammate planes, no candidate near a teammate, "continue" invalid),
    the network's logits, the best valid action at every decision. The image is as large as the
    map, or ``image_size``."""
    from lags_rl.checkpoint import config_of, load_checkpoint
    from lags_rl.team_env import make_team_agent

    state = load_checkpoint(checkpoint)
    config = config_of(state)
    agent = make_team_agent(config)
    agent.load_state_dict(state["model"])
    encoder = agent.get_policy_operator().module[0].module  # PooledConvEncoder
    head = next(m for m in agent.modules() if isinstance(m, CandidateHead))
    task = ExplorationTask([grid_map], config.env.__class__(
        **{**config.env.__dict__, "start": start, "max_steps": settings.max_steps,
           "sensor_radius": settings.sensor_radius, "sensor_beams": settings.sensor_beams,
           "image_size": image_size or (max(grid_map.height, 20), max(grid_map.width, 20))}))
    rng = np.random.default_rng(0)
    obs = task.reset(rng)
    steps = 0
    with torch.no_grad():
        while True:
            t = {k: torch.as_tensor(v) for k, v in obs.items()}
            image = torch.cat([t["image"], torch.zeros(2, *t["image"].shape[1:])])
            embedding = encoder.fc(encoder.conv(image.unsqueeze(0)))[0]
            logits = head(embedding, t["position"], t["candidate_points"], t["candidate_mi"],
                          t["candidate_distance"], t["candidate_clearance"], t["candidate_is_local"],
                          torch.zeros_like(t["candidate_mi"]))
            mask = torch.cat([t["action_mask"].bool(), torch.zeros(1, dtype=torch.bool)])
            logits[~mask] = -torch.inf
            obs, _, terminated, truncated, _ = task.step(int(torch.argmax(logits)), rng)
            steps += 1
            if terminated or truncated:
                return task.world.path_length, steps, task.stop_reason


def test_a_single_robot_run_trains_and_lags_pointer_replays_it_exactly(pointer_config, tmp_path):
    checkpoint = trained(pointer_config, tmp_path)
    grid_map = load_map(find_maps(pointer_config.maps)[0])
    method = make_method("lags-pointer", checkpoint=checkpoint)
    assert not method.team
    result = method.run(grid_map, (5, 5), SETTINGS, np.random.default_rng(0))
    assert result.robots in (None, 1) and result.steps >= 1
    path, steps, reason = replay(checkpoint, grid_map, (5, 5), SETTINGS)
    assert (result.path_length, result.steps, result.stop_reason) == pytest.approx((path, steps, reason))
    again = make_method("lags-pointer", checkpoint=checkpoint).run(grid_map, (5, 5), SETTINGS, np.random.default_rng(1))
    assert again.path_length == result.path_length  # deterministic: the mode of the masked categorical


def test_pointer_image_training_sees_maps_padded_or_downsampled_as_in_training(pointer_config, tmp_path):
    """``image=training``: the network's image is the checkpoint's env.image_size (40x40), a smaller
    map padded and a larger one downsampled (f = 2), exactly as the plain task builds it."""
    checkpoint = trained(pointer_config, tmp_path)
    small = load_map(find_maps(pointer_config.maps)[0])  # 20x29
    large = two_rooms(40, 28, door=6, name="large")  # 42x59: downsampled by 2 into 40x40
    for grid_map, start in ((small, (5, 5)), (large, (5, 5))):
        method = make_method("lags-pointer", checkpoint=checkpoint, learned_stop=False, image="training")
        result = method.run(grid_map, start, SETTINGS, np.random.default_rng(0))
        assert method.task_config(grid_map, [start], SETTINGS).env.image_size == (40, 40)
        path, steps, reason = replay(checkpoint, grid_map, start, SETTINGS, image_size=(40, 40))
        assert (result.path_length, result.steps, result.stop_reason) == pytest.approx((path, steps, reason))
    full = make_method("lags-pointer", checkpoint=checkpoint)
    full.load()
    assert full.task_config(large, [(5, 5)], SETTINGS).env.image_size == large.shape  # the default: the map's size
    with pytest.raises(ValueError, match="image must be one of map, training, got 'half'"):
        make_method("lags-pointer", checkpoint=checkpoint, image="half")


def always_stop_checkpoint(pointer_config, tmp_path) -> str:
    learner = build_learner(pointer_config)
    head = next(m for m in learner.agent.modules() if isinstance(m, CandidateHead))
    with torch.no_grad():
        head.extra.weight.zero_()
        head.extra.bias[0].fill_(50.0)  # stop outscores every candidate
    path = tmp_path / "always_stop.pt"
    save(path, learner, pointer_config, {"updates": 1, "frames": 16, "episodes": 0})
    return str(path)


@pytest.mark.parametrize("learned_stop", [True, False])
def test_lags_pointer_can_ignore_the_learned_stop(pointer_config, tmp_path, learned_stop):
    """One robot has K + 1 actions (no continue): learned_stop=false masks the stop, index K."""
    checkpoint = always_stop_checkpoint(pointer_config, tmp_path)
    grid_map = load_map(find_maps(pointer_config.maps)[0])
    method = make_method("lags-pointer", checkpoint=checkpoint, learned_stop=learned_stop)
    result = method.run(grid_map, (5, 5), SETTINGS, np.random.default_rng(0))
    if learned_stop:
        assert result.stop_reason == "terminal" and result.steps == 1 and result.path_length == 0
    else:
        assert result.stop_reason != "terminal" and result.steps > 1 and result.explored_rate > 0.9


def test_mr_pointer_drives_every_robot_with_the_single_robot_weights(pointer_config, tmp_path):
    checkpoint = trained(pointer_config, tmp_path)
    grid_map = load_map(find_maps(pointer_config.maps)[0])
    method = make_method("mr-pointer", checkpoint=checkpoint, learned_stop=False)
    assert method.team
    starts = [(5, 5), (5, 20)]
    result = method.run(grid_map, starts, SETTINGS, np.random.default_rng(0))
    assert result.robots == 2 and len(result.robot_path_lengths) == 2 and result.explored_rate > 0.9
    assert all(p > 0 for p in result.robot_path_lengths)  # both robots drove
    again = method.run(grid_map, starts, SETTINGS, np.random.default_rng(0))
    assert again.path_length == result.path_length and again.steps == result.steps
    stop = make_method("mr-pointer", checkpoint=always_stop_checkpoint(pointer_config, tmp_path))
    stopped = stop.run(grid_map, starts, SETTINGS, np.random.default_rng(0))
    assert stopped.stop_reason == "terminal" and stopped.steps == 1 and stopped.path_length == 0


def test_the_shipped_pointer_checkpoint_loads_and_explores_maps_of_any_size(tmp_path):
    from kit import TEST_MAPS_DIR

    from envs.mapgen import generate_floor_plan

    method = make_method("lags-pointer")  # the best shipped one, checkpoints/lags_pointer_ppo.pt
    large = GridMap.from_array(generate_floor_plan(120, 160, np.random.default_rng([99, 0])), name="large")
    for grid_map in (load_map(TEST_MAPS_DIR / "gen_60x80_s1_0.png"), large):
        start = grid_map.random_start(np.random.default_rng(0))
        result = method.run(grid_map, start, EpisodeSettings(max_steps=8), np.random.default_rng(0))
        assert result.steps >= 1 and result.explored_rate > 0.1
    assert method._config.env.reward == "path" and method._config.env.robots == 1
    assert method._config.loss.algorithm == "ppo" and method._config.model.candidate_attention == 1


def test_the_privileged_critic_reads_the_true_explored_rate_and_the_actor_never_does(pointer_config, tmp_path):
    """model.privileged_critic: V(s) = w . [embedding, e] + b; the actor's logits and action do not
    change when the true explored rate e does, the value changes by exactly w_e * delta e; a run
    trains and lags-pointer replays it like any other pointer checkpoint."""
    import dataclasses

    from lags_rl.team_env import make_team_env, team_key

    config = dataclasses.replace(pointer_config, model=dataclasses.replace(pointer_config.model, privileged_critic=True))
    learner = build_learner(config)
    critic = learner.agent.get_value_operator()
    policy = learner.agent.get_policy_operator()
    env = make_team_env(find_maps(config.maps), config, seed=0)
    td = env.reset()
    rate_key = team_key("observation", "explored_rate")
    with torch.no_grad():
        weight_e = next(m for m in critic.modules() if isinstance(m, RobotValue)).linear.weight[0, -1]
        values, logits = [], []
        for rate in (0.1, 0.6):
            probe = td.clone()
            probe.set(rate_key, torch.full_like(probe.get(rate_key), rate))
            values.append(critic(probe.clone()).get(team_key("state_value")))
            logits.append(policy(probe.clone()).get(team_key("logits")))
    assert torch.equal(logits[0], logits[1])
    assert (values[1] - values[0]).item() == pytest.approx(0.5 * weight_e.item(), rel=1e-4, abs=1e-6)
    assert weight_e.abs().item() > 0

    result = train(config, progress=False)
    assert result["status"] == "finished"
    checkpoint = str(tmp_path / "runs" / "pointer" / "checkpoint.pt")
    grid_map = load_map(find_maps(config.maps)[0])
    episode = make_method("lags-pointer", checkpoint=checkpoint).run(grid_map, (5, 5), SETTINGS, np.random.default_rng(0))
    assert (episode.path_length, episode.steps, episode.stop_reason) == pytest.approx(
        replay(checkpoint, grid_map, (5, 5), SETTINGS))


def test_a_privileged_critic_needs_the_candidate_policy():
    with pytest.raises(ValueError, match="privileged_critic.*model.kind=candidate"):
        load_config(None, ["model.privileged_critic=true"])


def test_resume_that_turns_on_the_privileged_critic_names_it_in_one_line(pointer_config, tmp_path, capsys):
    """model.privileged_critic changes the critic's weights (hidden + 1 inputs): a resume that
    switches it on is refused before anything is written, naming the override."""
    from lags_rl.train import main

    checkpoint = tmp_path / "pointer.pt"
    save(checkpoint, build_learner(pointer_config), pointer_config, {"updates": 1, "frames": 16, "episodes": 0})
    assert main(["--quiet", "--resume", str(checkpoint), "model.privileged_critic=true"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith(f"error: {checkpoint}: its weights do not fit the network of "
                          f"model.privileged_critic=True (the checkpoint has False): ")
    assert err.endswith("a resumed run keeps its network: drop the override")
    assert not (tmp_path / "runs").exists()


def test_a_pointer_checkpoint_of_the_one_robot_layout_is_upgraded_with_the_same_outputs(pointer_config, tmp_path):
    """Version-1 pointer checkpoints of one robot read 3 image planes and had K + 1 actions; on
    load they get the team layout (zero weights for the teammate planes, a zero "continue" row),
    and the upgraded network gives the old network's logits on every old action and its action."""
    from tensordict import TensorDict

    from envs import BeamSensor
    from lags_rl.checkpoint import CHECKPOINT_VERSION, load_checkpoint, load_weights, save_atomic
    from lags_rl.dataclass_tree import to_dict
    from lags_rl.models import make_candidate_agent
    from lags_rl.team_env import GROUP, make_team_agent, make_team_env, team_key

    env = pointer_config.env
    torch.manual_seed(7)
    old = make_candidate_agent(3, pointer_config.model.hidden, float(BeamSensor(env.sensor_radius, env.sensor_beams).max_gain),
                               float(env.sensor_radius), group=GROUP, n_extra=1, teammates=False)
    head = next(m for m in old.modules() if isinstance(m, CandidateHead))
    with torch.no_grad():
        head.extra.bias.fill_(0.3)
        head.phi[0].weight[:, 7:] = 0.0  # version 1 had 7 candidate features: the two rule features were not read
    weights = old.state_dict()
    phi = next(key for key in weights if key.endswith("phi.0.weight"))
    weights[phi] = weights[phi][:, :7].clone()
    path = tmp_path / "v1.pt"
    save_atomic({"version": 1, "config_version": 2, "model": weights, "optimizer": None, "scheduler": None,
                 "counters": {"updates": 1, "frames": 1, "episodes": 0}, "config": to_dict(pointer_config)}, path)
    state = load_checkpoint(path)
    assert state["version"] == CHECKPOINT_VERSION == 3 and state["model"][phi].shape[1] == 9
    new = make_team_agent(pointer_config)
    load_weights(new, state["model"], path, "the team layout")
    td = make_team_env(find_maps(pointer_config.maps), pointer_config, seed=0).reset()
    image = td.get(team_key("observation", "image"))
    assert image.shape[-3] == 5 and not image[..., 3:, :, :].any()
    view = TensorDict({GROUP: td.get(GROUP).clone()}, batch_size=[])
    view.set(team_key("observation", "image"), image[..., :3, :, :])
    view.set(team_key("action_mask"), td.get(team_key("action_mask"))[..., :-1])
    with torch.no_grad():
        before = old.get_policy_operator()(view).get(team_key("logits"))
        after = new.get_policy_operator()(td.clone()).get(team_key("logits"))
    k = env.max_candidates
    assert after.shape[-1] == k + 2 and torch.allclose(after[..., : k + 1], before, atol=1e-6)
    assert not td.get(team_key("action_mask"))[..., k + 1].any()  # "continue" is masked with one robot


@pytest.mark.parametrize("checkpoint, steps, to_95, path", [
    ("lags_pointer_teacher.pt", 14, 257.9238815542511, 419.350288425444),
    ("lags_pointer_attention.pt", 15, 255.4386001800126, 522.3624817342638),
    ("lags_pointer_ppo.pt", 14, 257.33809511662423, 420.492424049175),
])
def test_a_shipped_teacher_pointer_gives_its_published_episode(houseexpo_dir, tmp_path, checkpoint, steps, to_95, path):
    """checkpoints/lags_pointer_teacher.pt, lags_pointer_attention.pt and lags_pointer_ppo.pt (exported
    from the runs on docs/methods/lags_pointer_teacher.md) replay episode 0 of their published evaluations on one
    HouseExpo map exactly: the same start, decisions and path (the runs' episodes.jsonl, 5 episodes
    per map, common random numbers, seed 0)."""
    import json

    from lags_rl.evaluate import main

    out = tmp_path / "replay"
    assert main(["--maps", str(houseexpo_dir / "60x80" / "00922f91aa09dbdda3a74489ea0e21eb.png"), "--episodes", "1",
                 "--seed", "0", "--common-random-numbers", "--methods",
                 f"pointer:checkpoint=checkpoints/{checkpoint}:learned_stop=false", "--workers", "1",
                 "--quiet", "--no-figures", "--out", str(out)]) == 0
    row = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert row["start"] == [52, 68] and row["steps"] == steps and row["stop_reason"] == "no_candidates"
    assert row["path_length_to_95"] == pytest.approx(to_95, abs=1e-9)
    assert row["path_length"] == pytest.approx(path, abs=1e-9)


def test_a_pointer_trained_alone_with_a_teacher_drives_a_team():
    """A one-robot run's teacher is a training setting: the shipped teacher-trained pointer runs on
    every robot of a team (it was refused: a team's teacher needs the turns)."""
    from envs.task import EMBEDDED_MAPS, team_starts
    from lags_rl.methods.lags import SHIPPED

    grid_map = load_map(EMBEDDED_MAPS / "test" / "gen_60x80_s1_0.png")
    method = make_method("pointer", 2, checkpoint=str(SHIPPED / "lags_pointer_teacher.pt"), learned_stop=False)
    starts = team_starts(grid_map, 2, np.random.default_rng(0))
    result = method.run(grid_map, starts, EpisodeSettings(max_steps=6), np.random.default_rng(0))
    assert result.robots == 2 and result.steps >= 1 and result.explored_rate > 0.1
    assert method._config.teacher.rule == "lags-fixed"  # the checkpoint keeps its training config


@pytest.mark.parametrize("attention", [0, 1])
def test_with_candidate_attention_a_score_reads_the_other_valid_candidates_and_no_empty_slot(attention):
    """Without attention candidate 0's logit is a function of its own features (and the image);
    with ``model.candidate_attention`` it changes with another valid candidate's MI, never with an
    empty slot's contents, and so does the stop logit (it reads the candidates' largest phi)."""
    torch.manual_seed(0)
    head = CandidateHead(hidden=8, max_gain=100.0, radius=6.0, n_extra=2, attention=attention)
    k = 5
    position = torch.tensor([10, 10])
    points = torch.tensor([[12, 10], [10, 15], [5, 5], [14, 14], [0, 0]])
    mi, distance = torch.tensor([40.0, 10.0, 60.0, 5.0, 0.0]), torch.tensor([2.0, 5.0, 7.0, 6.0, 0.0])
    clearance, is_local = torch.tensor([3.0, 2.0, 4.0, 1.0, 0.0]), torch.tensor([1, 1, 0, 1, 0])
    valid = torch.tensor([True, True, True, True, False, True, False])  # slot 4 is empty; stop valid, continue not
    embedding = torch.randn(8)

    def logits(mi_, points_=points):
        with torch.no_grad():
            return head(embedding, position, points_, mi_, distance, clearance, is_local, torch.zeros(k), valid)

    base = logits(mi)
    other = logits(mi.clone().index_fill_(0, torch.tensor([2]), 5.0))  # a valid candidate changes
    empty = logits(mi.clone().index_fill_(0, torch.tensor([4]), 90.0), points.clone().index_fill_(0, torch.tensor([4]), 3))
    assert torch.isfinite(base).all()
    if attention:
        assert not torch.isclose(base[0], other[0]) and not torch.isclose(base[k], other[k])
        assert torch.allclose(base[:4], empty[:4], atol=1e-6) and torch.allclose(base[k:], empty[k:], atol=1e-6)
    else:
        assert torch.allclose(base[[0, 1, 3]], other[[0, 1, 3]]) and torch.allclose(base[k:], other[k:])
    batched = head(embedding.expand(3, 8), position.expand(3, 2), points.expand(3, k, 2), mi.expand(3, k),
                   distance.expand(3, k), clearance.expand(3, k), is_local.expand(3, k), torch.zeros(3, k),
                   torch.zeros(3, k + 2, dtype=torch.bool) if attention else None)  # no valid slot: still finite
    assert torch.isfinite(batched).all()


def test_a_higher_stop_threshold_stops_later_on_the_same_path():
    """``stop_threshold`` only decides when the robot stops: before it the episode is the one of
    ``learned_stop=false`` (the same decisions), so the path at the stop grows with the threshold
    and never passes the path with the stop ignored; a threshold below every stop probability
    stops at the first decision."""
    from envs.task import EMBEDDED_MAPS
    from lags_rl.methods.lags import SHIPPED

    grid_map = load_map(EMBEDDED_MAPS / "test" / "gen_60x80_s1_0.png")
    checkpoint = str(SHIPPED / "lags_pointer_attention.pt")
    settings = EpisodeSettings(max_steps=40)
    start = grid_map.random_start(np.random.default_rng(0))

    def run(**options):
        method = make_method("pointer", checkpoint=checkpoint, **options)
        return method.run(grid_map, [start], settings, np.random.default_rng(0))

    ignored = run(learned_stop=False)
    first = run(stop_threshold=1e-9)
    assert first.stop_reason == "terminal" and first.steps == 1 and first.path_length == 0
    paths = [run(stop_threshold=t).path_length for t in (0.3, 0.6, 0.9, 0.99)]
    assert paths == sorted(paths) and paths[-1] <= ignored.path_length + 1e-9
    assert paths[0] < ignored.path_length  # the policy does stop before the end on this map
    with pytest.raises(ValueError, match="stop_threshold must be in"):
        make_method("pointer", checkpoint=checkpoint, stop_threshold=1.5)
    with pytest.raises(ValueError, match="learned_stop=false"):
        make_method("pointer", checkpoint=checkpoint, stop_threshold=0.5, learned_stop=False)
