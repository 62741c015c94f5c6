"""The pointer's teacher (lags_rl.teacher): the batched LAGS rule at omega = 0 against the numpy
rule one decision at a time (lags_rl.agent.select_action), the candidate features that express
its score, and DAgger in the training loop."""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from envs import BeamSensor
from kit import first_batch
from lags_rl.agent import select_action
from lags_rl.config import LagsScoring, load_config
from lags_rl.models import candidate_features
from lags_rl.teacher import Teacher, rule_scores, teacher_actions
from lags_rl.team_env import GROUP, make_team_env, team_key
from lags_rl.learner import build_learner, update

TABLE = ("candidate_mi", "candidate_distance", "candidate_clearance", "candidate_mask")


def reference(obs: dict, max_gain: float, scoring: LagsScoring, rho: float) -> int:
    """The teacher from the numpy rule: stop past rho, else select_action at omega = 0."""
    k = len(obs["candidate_mask"])
    return k if obs["explored_rate"][0] > rho else select_action(obs, 0.0, False, max_gain, scoring)


def observations(config, steps: int, seed: int):
    """The group env's observations over ``steps`` decisions of random valid actions."""
    env = make_team_env(config.maps, config, seed=seed)
    rng = np.random.default_rng(seed)
    td, seen = env.reset(), []
    for _ in range(steps):
        seen.append(td.get(team_key("observation")).clone())
        mask = td.get(team_key("action_mask"))[0, :-2].numpy()
        valid = np.flatnonzero(mask)
        action = int(rng.choice(valid)) if len(valid) else mask.shape[0]
        td.set(team_key("action"), torch.tensor([action]))
        td = env.step(td).get("next")
        if td.get("done").any():
            td = env.reset()
    env.close()
    return torch.stack(seen)


@pytest.mark.parametrize("source", ["frontier", "lattice"])
def test_the_teacher_picks_what_select_action_picks_at_omega_0_on_the_envs_observations(test_maps_dir, source):
    config = load_config(None, [f"maps=[{test_maps_dir / 'gen_60x80_s1_0.png'}]", "model.kind=candidate",
                                f"env.candidate_source={source}", "env.max_steps=40"])
    seen = observations(config, 40, seed=3)
    max_gain = float(BeamSensor(config.env.sensor_radius, config.env.sensor_beams).max_gain)
    observation = seen
    observation.get("explored_rate")[::5] = 0.97  # every fifth state past rho: the privileged stop
    got = teacher_actions(observation, max_gain, config.scoring, config.env.rho)
    assert got.shape == (40, 1)
    want = [reference({key: observation.get(key)[t, 0].numpy() for key in (*TABLE, "explored_rate")},
                      max_gain, config.scoring, config.env.rho) for t in range(40)]
    assert got[:, 0].tolist() == want
    k = config.env.max_candidates
    assert (got[::5] == k).all() and (got[1::5] < k).any()


def test_the_true_gain_teacher_is_the_rule_reading_each_candidates_true_gain_for_its_mi(test_maps_dir):
    """``teacher.rule=true-gain`` on the env's observations: the numpy rule (select_action at
    omega = 0) given ``candidate_true_gain`` as the MI; on these decisions it differs from
    ``lags-fixed`` somewhere (so the key is read)."""
    from lags_rl.teacher import TeacherRule

    config = load_config(None, [f"maps=[{test_maps_dir / 'gen_60x80_s1_0.png'}]", "model.kind=candidate",
                                "env.candidate_source=lattice", "env.max_steps=40", "teacher.rule=true-gain"])
    seen = observations(config, 40, seed=3)
    max_gain = float(BeamSensor(config.env.sensor_radius, config.env.sensor_beams).max_gain)
    got = TeacherRule(config)(seen)
    rows = [{key: seen.get(key)[t, 0].numpy() for key in (*TABLE, "explored_rate")} for t in range(40)]
    for t, row in enumerate(rows):
        row["candidate_mi"] = seen.get("candidate_true_gain")[t, 0].numpy()
    assert got[:, 0].tolist() == [reference(row, max_gain, config.scoring, config.env.rho) for row in rows]
    assert (got != TeacherRule(config, "lags-fixed")(seen)).any()


def test_the_true_gain_teacher_skips_a_near_candidate_whose_scan_reveals_no_free_cell():
    """A near candidate with a large MI but no true gain (it looks at unknown walls) and a far one
    with both: ``lags-fixed`` takes the near one, ``true-gain`` the far one."""
    from lags_rl.teacher import TeacherRule

    config = load_config(None, ["model.kind=candidate", "teacher.rule=true-gain"])
    max_gain = float(BeamSensor(config.env.sensor_radius, config.env.sensor_beams).max_gain)
    obs = TensorDict({
        "candidate_mask": torch.tensor([[True, True]]),
        "candidate_mi": torch.tensor([[0.5, 0.5]]) * max_gain,
        "candidate_true_gain": torch.tensor([[0.0, 0.5]]) * max_gain,
        "candidate_distance": torch.tensor([[5.0, 40.0]]),
        "candidate_clearance": torch.tensor([[5.0, 5.0]]),
        "candidate_points": torch.tensor([[[10, 10], [40, 40]]]),
        "explored_rate": torch.tensor([[0.5]]),
    }, batch_size=[1])
    assert TeacherRule(config, "lags-fixed")(obs).tolist() == [0]
    assert TeacherRule(config)(obs).tolist() == [1]


@pytest.mark.parametrize("use_local", [True, False])
def test_the_batched_rule_equals_the_numpy_rule_on_random_tables_with_ties(use_local):
    rng = np.random.default_rng(0)
    scoring, max_gain, k, n = LagsScoring(use_local=use_local), 300.0, 8, 400
    mi = rng.choice([0.0, 3.0, 50.0, 120.0, 210.0, 300.0], size=(n, k)).astype(np.float32)  # ties on purpose
    distance = rng.choice([0.0, 4.0, 9.5, 20.0], size=(n, k)).astype(np.float32)
    clearance = rng.integers(0, 4, size=(n, k)).astype(np.float32)
    mask = rng.random((n, k)) < 0.7
    mask[:5] = False  # no candidate at all: stop
    explored = rng.choice([0.5, 0.96], size=(n, 1)).astype(np.float32)
    obs = TensorDict({"candidate_mi": torch.from_numpy(mi), "candidate_distance": torch.from_numpy(distance),
                      "candidate_clearance": torch.from_numpy(clearance), "candidate_mask": torch.from_numpy(mask),
                      "explored_rate": torch.from_numpy(explored)}, batch_size=[n])
    got = teacher_actions(obs, max_gain, scoring, 0.95).tolist()
    want = [reference({"candidate_mi": mi[i], "candidate_distance": distance[i], "candidate_clearance": clearance[i],
                       "candidate_mask": mask[i], "explored_rate": explored[i]}, max_gain, scoring, 0.95) for i in range(n)]
    assert got == want and got[:5] == [k] * 5


def test_the_candidate_features_express_the_rules_score_at_omega_0_exactly():
    """local + eta (1 - d) (eq. 14 at omega = 0) from the two rule features is the rule's score."""
    rng = np.random.default_rng(1)
    scoring, max_gain, radius, k = LagsScoring(), 250.0, 8.0, 10
    mi = torch.from_numpy(rng.uniform(0, 260, (50, k)).astype(np.float32))
    distance = torch.from_numpy(rng.uniform(1, 60, (50, k)).astype(np.float32))
    clearance = torch.from_numpy(rng.integers(0, 4, (50, k)).astype(np.float32))
    mask = torch.ones(50, k, dtype=torch.bool)
    mask[:, 7:] = False
    for table in (mi, distance, clearance):
        table[~mask] = 0.0  # empty slots are zero, as the env writes them
    features = candidate_features(torch.zeros(50, 2), torch.zeros(50, k, 2), mi, distance, clearance,
                                  torch.zeros(50, k), None, max_gain, radius, scoring)
    assert features.shape == (50, k, 9)
    expressed = features[..., 8].double() + scoring.eta * (1.0 - features[..., 7].double())
    rule = rule_scores(mi, distance, clearance, mask, 0.0, max_gain, scoring)
    assert torch.allclose(expressed[mask], rule[mask], atol=1e-6)


@pytest.fixture()
def teacher_config(tmp_path, test_maps_dir):
    return load_config(None, [
        f"maps=[{test_maps_dir / 'gen_60x80_s1_0.png'}]", "env.image_size=[60, 80]", "env.max_steps=20",
        "env.reward=path", "model.kind=candidate", "model.hidden=32", "collector.frames_per_batch=32",
        "collector.workers=1", "optim.total_frames=96", "teacher.rule=lags-fixed", "teacher.imitation_frames=64",
        "teacher.clone_decay_frames=64", "teacher.clone_coef=0.5", "teacher.replay_batches=0",
        f"logger.log_dir={tmp_path / 'runs'}", "logger.eval_every=0", "logger.image_every=0",
    ])


def test_the_cloning_weight_is_1_while_imitating_then_decays_linearly_to_0(teacher_config):
    teacher = build_learner(teacher_config).teacher
    assert [teacher.clone_weight(f) for f in (0, 63, 64, 96, 128, 500)] == [1.0, 1.0, 0.5, 0.25, 0.0, 0.0]
    assert teacher.imitating(63) and not teacher.imitating(64)


def test_while_imitating_the_actor_learns_the_teachers_labels_only(teacher_config):
    """In the DAgger phase the policy gradient is not applied: the pointer head's step is the
    same whatever the rewards were; after it, the rewards change it (the A2C term is back)."""
    batch = first_batch(teacher_config)
    scrambled = batch.clone()
    reward = scrambled.get(("next", GROUP, "reward"))
    scrambled.set(("next", GROUP, "reward"), -3.0 * reward + torch.randn_like(reward))

    def head_after(data, frames):
        learner = build_learner(teacher_config)  # the same seed: the same initial weights
        stats = update(learner, data.clone(), 40.0, frames)
        head = next(m for m in learner.agent.modules() if type(m).__name__ == "CandidateHead")
        return torch.cat([p.detach().reshape(-1) for p in head.parameters()]), stats

    imitating, stats = head_after(batch, 0)
    assert torch.equal(imitating, head_after(scrambled, 0)[0])
    assert stats["clone_weight"] == 1.0 and 0.0 <= stats["teacher_agreement"] <= 1.0 and "loss_clone" in stats
    assert not torch.equal(head_after(batch, 64)[0], head_after(scrambled, 64)[0])


def dagger_on_one_batch(config, steps: int):
    """Label one collected batch, aggregate it, take ``steps`` cross-entropy steps on replayed
    minibatches; (labelled batch, agreement before, agreement after)."""
    batch = first_batch(config)
    learner = build_learner(config)
    teacher = learner.teacher
    labelled = teacher.label(batch)
    teacher.add(labelled)
    assert len(teacher.aggregate) == batch.numel()
    _, before = teacher.cross_entropy(labelled)
    for group in learner.optimizer.param_groups:
        group["lr"] = 3e-3
    for _ in range(steps):
        loss, _ = teacher.cross_entropy(teacher.replay())
        learner.optimizer.zero_grad()
        loss.backward()
        learner.optimizer.step()
    _, after = teacher.cross_entropy(labelled)
    return labelled, before, after


def test_dagger_on_a_fixed_labelled_batch_drives_the_agreement_up(teacher_config):
    _, before, after = dagger_on_one_batch(teacher_config, 70)
    assert after >= 0.9 and after > before


def test_a_teacher_needs_the_pointer_and_a_team_needs_the_turns():
    from lags_rl.config import ConfigError

    with pytest.raises(ConfigError, match="teacher.rule"):
        load_config(None, ["teacher.rule=lags-fixed"])  # model.kind=lags
    with pytest.raises(ConfigError, match="model.turn_order=true"):
        load_config(None, ["teacher.rule=lags-fixed", "model.kind=candidate", "env.robots=2"])
    assert load_config(None, ["teacher.rule=lags-fixed", "model.kind=candidate", "env.robots=2",
                              "model.turn_order=true"]).teacher.enabled


def team_reference(obs: dict, step: int, max_gain: float, scoring: LagsScoring, rho: float, radius: float) -> list[int]:
    """The team teacher by hand: in the turn order of ``step``, each robot's select_action at
    omega = 0 over its candidates not within ``radius`` of the targets chosen before it, one
    earlier choice at a time (a choice that would leave it no candidate does not narrow it); stop
    past rho or with no candidate."""
    n = len(obs["candidate_mask"])
    k = obs["candidate_mask"].shape[-1]
    actions, chosen = [k] * n, []
    for turn in range(n):
        robot = (step + turn) % n
        own = {key: np.asarray(value[robot]) for key, value in obs.items()}
        if own["explored_rate"][0] > rho or not own["candidate_mask"].any():
            continue
        free = own["candidate_mask"].astype(bool)
        for target in chosen:
            narrower = free & np.array([np.abs(own["candidate_points"][j] - target).max() > radius for j in range(k)])
            if narrower.any():
                free = narrower
        own["candidate_mask"] = free
        actions[robot] = select_action(own, 0.0, False, max_gain, scoring)
        chosen.append(own["candidate_points"][actions[robot]])
    return actions


def team_decisions(config, decisions: int, seed: int):
    """(observation, team decision ``step_count``) of the team env at each of ``decisions``
    decisions of random valid actions (a new episode after each end)."""
    env = make_team_env(config.maps, config, seed=seed)
    rng = np.random.default_rng(seed)
    td = env.reset()
    for _ in range(decisions):
        yield td.get(team_key("observation")), td.get("step_count")
        mask = td.get(team_key("action_mask"))[:, :-2].numpy()
        action = [int(rng.choice(np.flatnonzero(row))) if row.any() else mask.shape[1] for row in mask]
        td.set(team_key("action"), torch.tensor(action))
        td = env.step(td).get("next")
        if td.get("done").any():
            td = env.reset()
    env.close()


def test_the_team_teacher_takes_the_rule_in_the_policys_turns(teacher_config):
    """Three robots, turns: teacher_actions equals team_reference decision by decision on the
    team env's observations, and no two robots of a decision are taught targets within the radius
    unless one had no other candidate."""
    import dataclasses

    config = dataclasses.replace(teacher_config, env=dataclasses.replace(teacher_config.env, robots=3),
                                 model=dataclasses.replace(teacher_config.model, turn_order=True))
    max_gain = float(BeamSensor(config.env.sensor_radius, config.env.sensor_beams).max_gain)
    checked, radius = 0, 4.0
    for obs, step in team_decisions(config, 30, seed=2):
        got = teacher_actions(obs, max_gain, config.scoring, config.env.rho, step, radius)
        numpy_obs = {key: obs.get(key).numpy() for key in ("candidate_mask", "candidate_mi", "candidate_distance",
                                                            "candidate_clearance", "candidate_points",
                                                            "explored_rate", "candidate_is_local")}
        assert got.tolist() == team_reference(numpy_obs, int(step[0]), max_gain, config.scoring, config.env.rho,
                                              radius)
        checked += 1
    assert checked == 30


def test_dagger_teaches_a_turn_ordered_team(teacher_config):
    """A 2-robot team with turns: the labels go through the turn-ordered distribution and DAgger
    on a fixed batch drives the agreement (the student's mode equals the teacher's) to 0.9."""
    import dataclasses

    config = dataclasses.replace(teacher_config, env=dataclasses.replace(teacher_config.env, robots=2),
                                 model=dataclasses.replace(teacher_config.model, turn_order=True))
    labelled, before, after = dagger_on_one_batch(config, 70)
    assert labelled.get((GROUP, Teacher.LABEL)).shape == (config.collector.frames_per_batch, 2)
    assert after >= 0.9 and after > before


def test_the_team_picture_of_a_map_larger_than_the_image_shows_it_reduced():
    """A generated map larger than env.image_size is seen reduced by an integer factor: the
    picture marks the robot at its reduced cell, also below where the crop to the map would end
    (it indexed the image with map cells, then cut the robot off, and stopped two runs)."""
    from lags_rl.monitor import RunLogger

    image = torch.zeros(3, 1, 5, 10, 10)
    image[:, :, 0, 6:] = 1.0  # reduced blocks that hold a wall are walls: the crop to the map alone ends at row 7
    positions = torch.tensor([[[2, 3]], [[12, 15]], [[19, 4]]])  # a 20x20 map in a 10x10 image: factor 2
    batch = TensorDict({GROUP: TensorDict({"observation": TensorDict({"image": image, "position": positions},
                                                                      batch_size=[3, 1])}, batch_size=[3, 1]),
                        ("next", "done"): torch.zeros(3, 1, dtype=torch.bool)}, batch_size=[3])

    class Writer:
        images = []

        def add_image(self, tag, picture, step, dataformats="CHW"):
            self.images.append(np.asarray(picture))

    writer = Writer()
    RunLogger(types.SimpleNamespace(experiment=writer), config=None).log_rollout_image({"frames": 1}, batch)
    (picture,) = writer.images
    scale = picture.shape[0] // 10
    r, c = 19 // 2, 4 // 2
    block = picture[r * scale: (r + 1) * scale, c * scale: (c + 1) * scale].reshape(-1, 3)
    assert (block != 255).any(axis=1).mean() > 0.5  # the robot's colour at its reduced cell, not white floor


def coordinated_reference(obs: dict, step: int, rho: float, sensor_radius: float, radius: float) -> list[int]:
    """Burgard's rule by hand on the candidates, in the turn order of ``step``: each robot takes,
    among its candidates not within ``radius`` (Chebyshev) of a target chosen before it (unless
    that leaves none), the largest utility minus path / R, the utility 1 less ``1 - dist / R`` for
    every target chosen before within R (Euclidean), the first of equal scores; stop past rho or
    with no candidate."""
    n, k = obs["candidate_mask"].shape
    actions, chosen = [k] * n, []
    for turn in range(n):
        robot = (step + turn) % n
        mask, points = obs["candidate_mask"][robot].astype(bool), obs["candidate_points"][robot].astype(float)
        if obs["explored_rate"][robot][0] > rho or not mask.any():
            continue
        for target in chosen:
            narrower = mask & np.array([np.abs(points[j] - target).max() > radius for j in range(k)])
            if narrower.any():
                mask = narrower
        best, best_score = None, -np.inf
        for j in np.flatnonzero(mask):
            utility = 1.0 - sum(max(0.0, 1.0 - float(np.hypot(*(points[j] - t))) / sensor_radius) for t in chosen)
            score = utility - obs["candidate_distance"][robot][j] / sensor_radius
            if score > best_score:
                best, best_score = j, score
        actions[robot] = int(best)
        chosen.append(points[best])
    return actions


def test_the_coordinated_teacher_is_burgards_rule_on_the_candidates_in_the_policys_turns(teacher_config):
    """Three robots, turns: coordinated_actions (through TeacherRule, as DAgger calls it) equals
    coordinated_reference decision by decision on the team env's observations; some decisions
    have robots whose choice the discount changed (a robot's pick differs from its nearest
    candidate), so the test sees the discount."""
    import dataclasses

    from lags_rl.teacher import TeacherRule

    config = dataclasses.replace(teacher_config, env=dataclasses.replace(teacher_config.env, robots=3),
                                 model=dataclasses.replace(teacher_config.model, turn_order=True),
                                 teacher=dataclasses.replace(teacher_config.teacher, rule="coordinated"))
    rule = TeacherRule(config)
    checked, discounted = 0, 0
    keys = ("candidate_mask", "candidate_distance", "candidate_points", "explored_rate")
    for obs, step in team_decisions(config, 30, seed=5):
        got = rule(obs, step).tolist()
        numpy_obs = {key: obs.get(key).numpy() for key in keys}
        assert got == coordinated_reference(numpy_obs, int(step[0]), config.env.rho, config.env.sensor_radius,
                                            config.env.teammate_radius)
        for robot, action in enumerate(got):
            mask = numpy_obs["candidate_mask"][robot].astype(bool)
            if action < mask.shape[0] and mask.any():
                nearest = int(np.argmin(np.where(mask, numpy_obs["candidate_distance"][robot], np.inf)))
                discounted += action != nearest
        checked += 1
    assert checked == 30 and discounted > 0


def test_dagger_teaches_the_coordinated_rule_to_a_turn_ordered_team(teacher_config):
    import dataclasses

    config = dataclasses.replace(teacher_config, env=dataclasses.replace(teacher_config.env, robots=2),
                                 model=dataclasses.replace(teacher_config.model, turn_order=True),
                                 teacher=dataclasses.replace(teacher_config.teacher, rule="coordinated"))
    labelled, before, after = dagger_on_one_batch(config, 70)
    assert labelled.get((GROUP, Teacher.LABEL)).shape == (config.collector.frames_per_batch, 2)
    assert after >= 0.9 and after > before


def test_the_teacher_method_with_one_robot_is_lags_fixed_at_omega_0_up_to_rho(test_maps_dir):
    """``teacher`` (rule lags-fixed, the shipped team config's lattice candidates) drives one robot
    along the path of ``lags-fixed:omega=0:source=lattice`` until rho, then stops there: the same
    path to 95 % and trace up to it, an end at the first decision past rho."""
    from envs import load_map
    from lags_rl.methods import EpisodeSettings, make_method

    grid_map = load_map(test_maps_dir / "gen_60x80_s1_0.png")
    settings = EpisodeSettings()
    start = grid_map.random_start(np.random.default_rng(0))
    teacher = make_method("teacher").run(grid_map, [start], settings, np.random.default_rng(0))
    rule = make_method("lags-fixed", omega=0.0, source="lattice").run(grid_map, start, settings,
                                                                              np.random.default_rng(0))
    assert teacher.path_length_to_95 == pytest.approx(rule.path_length_to_95)
    up_to = [point for point in rule.trace if point[0] <= rule.path_length_to_95]
    assert np.allclose(np.array(teacher.trace[:len(up_to)]), np.array(up_to))
    assert teacher.path_length < rule.path_length and teacher.explored_rate > settings.rho


def test_the_teacher_method_names_a_bad_rule_or_config_in_one_line(tmp_path):
    from lags_rl.methods import make_method

    with pytest.raises(ValueError, match="teacher: rule must be one of lags-fixed, true-gain, coordinated, got 'nf'"):
        make_method("teacher", rule="nf")
    with pytest.raises(ValueError, match="teacher: config: .*nowhere.yaml: no such config file"):
        make_method("teacher", config=str(tmp_path / "nowhere.yaml"))
    with pytest.raises(ValueError, match="model.kind=lags; the teacher labels the candidate pointer"):
        make_method("teacher", config="configs/lags.yaml")


def test_the_coordinated_teacher_weighs_the_discount_against_the_path_in_sensor_radii():
    """Robot 0 takes A; robot 1's candidate B lies 10 cells from A (utility 1 - 10/20 = 0.5) at a
    path of 10, C is undiscounted at 25: B scores 0.5 - 0.5 = 0 and C 1 - 1.25 = -0.25, so B; with
    the path weighed half (beta 0.5), C. Past rho every robot stops."""
    from lags_rl.teacher import coordinated_actions

    obs = TensorDict({
        "candidate_mask": torch.tensor([[True, True, False], [True, True, False]]),
        "candidate_points": torch.tensor([[[10, 10], [60, 60], [0, 0]], [[10, 20], [40, 40], [0, 0]]]),
        "candidate_distance": torch.tensor([[5.0, 50.0, 0.0], [10.0, 25.0, 0.0]]),
        "explored_rate": torch.tensor([[0.5], [0.5]]),
    }, batch_size=[2])
    step = torch.zeros(1, dtype=torch.long)
    assert coordinated_actions(obs, 0.95, 20.0, 1.0, step, 4.0).tolist() == [0, 0]
    assert coordinated_actions(obs, 0.95, 20.0, 0.5, step, 4.0).tolist() == [0, 1]
    assert coordinated_actions(obs, 0.95, 20.0, 1.0, step, 12.0).tolist() == [0, 1]  # B within the turn radius of A
    obs.get("explored_rate").fill_(0.97)
    assert coordinated_actions(obs, 0.95, 20.0, 1.0, step, 4.0).tolist() == [3, 3]
