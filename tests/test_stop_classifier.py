"""The stop classifier: its belief statistics by hand, its network against scikit-learn's, its file,
the threshold table, ``pointer:stop_classifier=PATH`` against ``learned_stop=false``, and
``python -m lags_rl.fit_stop`` end to end."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from kit import REPO, two_rooms
from test_pointer import SETTINGS, always_stop_checkpoint, pointer_config  # noqa: F401 - the fixture

from envs import BeamSensor, ExplorationWorld, find_maps, load_map
from envs.sensor import FREE, UNKNOWN
from lags_rl.fit_stop import FitEpisode, _episode, episode_map, fit, main, stop_table
from lags_rl.methods import make_method
from lags_rl.stop_classifier import STAT_NAMES, BeliefStats, StopClassifier, StopClassifierError, load_stop_classifier


def constant(logit: float, threshold: float = 0.5) -> StopClassifier:
    """A classifier whose probability is sigmoid(logit) whatever it reads."""
    s = len(STAT_NAMES)
    return StopClassifier(torch.zeros(s), torch.ones(s), [torch.zeros(s, 1)], [torch.tensor([logit])], threshold)


def test_belief_stats_by_hand():
    world = ExplorationWorld(two_rooms(6, 8, door=1), start=(2, 2), sensor=BeamSensor(4, 180))
    stats = BeliefStats()
    first = dict(zip(STAT_NAMES, stats(world)))
    belief = world.belief.array
    known_free = np.count_nonzero(belief == FREE)
    frontier = world.frontiers()
    assert first["log_frontier_cells"] == pytest.approx(np.log1p(len(frontier)))
    assert first["frontier_per_known_free"] == pytest.approx(len(frontier) / known_free)
    assert first["known_free_share"] == pytest.approx(known_free / belief.size)
    assert first["known_share"] == pytest.approx(np.count_nonzero(belief != UNKNOWN) / belief.size)
    reps = world.frontier_clusters().representatives
    assert first["mi_sum_per_known_free"] == pytest.approx(world.mi_gain(reps).sum() / known_free)
    assert first["log_path"] == 0 and all(first[f"gain_per_path_{k}"] == 0 for k in (1, 3, 6))
    target = tuple(frontier[-1])
    driven = world.move_to(target)
    second = dict(zip(STAT_NAMES, stats(world)))
    gained = np.count_nonzero(world.belief.array == FREE) - known_free
    assert gained > 0
    assert second["gain_per_path_1"] == pytest.approx(gained / max(driven, 1.0))
    assert second["gain_per_known_free_1"] == pytest.approx(gained / (known_free + gained))
    assert second["gain_per_path_3"] == 0  # fewer than 3 decisions back
    assert second["log_path"] == pytest.approx(np.log1p(driven))


def test_the_network_gives_scikit_learns_probabilities_and_survives_its_file(tmp_path):
    from sklearn.neural_network import MLPClassifier
    from sklearn.preprocessing import StandardScaler

    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 2.0, size=(400, len(STAT_NAMES)))
    y = x[:, 0] + 0.5 * x[:, 4] ** 2 > 4
    scaler = StandardScaler().fit(x)
    mlp = MLPClassifier((16, 8), max_iter=300, random_state=0).fit(scaler.transform(x), y)
    classifier = StopClassifier.from_sklearn(scaler, mlp, threshold=0.8, info={"seed": 0})
    expected = mlp.predict_proba(scaler.transform(x[:50]))[:, 1]
    assert classifier.probability(x[:50]) == pytest.approx(expected, abs=1e-9)
    classifier.save(tmp_path / "stop.pt")
    again = load_stop_classifier(tmp_path / "stop.pt")
    assert again.threshold == 0.8 and again.info == {"seed": 0}
    assert again.probability(x[:50]) == pytest.approx(expected, abs=1e-9)


def test_a_bad_stop_classifier_file_is_named_in_one_line(tmp_path):
    with pytest.raises(StopClassifierError, match=r"nothing\.pt: no such stop classifier"):
        load_stop_classifier(tmp_path / "nothing.pt")
    torch.save({"weights": [1]}, tmp_path / "other.pt")
    with pytest.raises(StopClassifierError, match=r"other\.pt: not a stop classifier"):
        load_stop_classifier(tmp_path / "other.pt")
    constant(0.0).save(tmp_path / "old.pt")
    state = torch.load(tmp_path / "old.pt", weights_only=True)
    state["stats"] = state["stats"][:-1]
    torch.save(state, tmp_path / "old.pt")
    with pytest.raises(StopClassifierError, match=r"old\.pt: its statistics .* fit it again"):
        load_stop_classifier(tmp_path / "old.pt")
    (tmp_path / "text.pt").write_text("hello")
    with pytest.raises(StopClassifierError) as info:
        load_stop_classifier(tmp_path / "text.pt")
    assert "\n" not in str(info.value)


def test_the_threshold_table_by_hand():
    # episode 0 passes rho at its third decision (path 30); episode 1 at its second (path 12)
    eps = [FitEpisode(np.zeros((4, 1)), np.array([0.5, 0.9, 0.96, 0.99]), np.array([0.0, 20.0, 30.0, 40.0]), 28.0, 50.0),
           FitEpisode(np.zeros((3, 1)), np.array([0.7, 0.97, 1.0]), np.array([0.0, 12.0, 18.0]), 10.0, 25.0)]
    probs = [np.array([0.1, 0.6, 0.8, 0.95]), np.array([0.2, 0.9, 0.99])]
    table = {row["threshold"]: row for row in stop_table(probs, eps, 0.95, thresholds=(0.5, 0.85, 0.97))}
    # 0.5: episode 0 stops at decision 1 (rate 0.9, short), episode 1 at decision 1 (12 / 10)
    assert table[0.5]["reached"] == 0.5 and table[0.5]["path_at_stop_over_path_to_rho"] == pytest.approx(1.2)
    # 0.85: episode 0 at decision 3 (40), episode 1 at decision 1 (12): (40 + 12) / (28 + 10)
    assert table[0.85]["reached"] == 1.0
    assert table[0.85]["path_at_stop_over_path_to_rho"] == pytest.approx(52 / 38)
    # 0.97: episode 0 never stops (its end, 50), episode 1 at decision 2 (18)
    assert table[0.97]["path_at_stop_over_path_to_rho"] == pytest.approx(68 / 38)


def test_fit_picks_the_smallest_threshold_that_reaches_often_enough():
    rng = np.random.default_rng(1)
    eps = []
    for _ in range(60):
        n = int(rng.integers(8, 14))
        rates = np.sort(rng.uniform(0.3, 1.0, n))
        rates[-1] = 1.0
        stats = np.repeat(rates[:, None], len(STAT_NAMES), axis=1) + rng.normal(0, 0.02, (n, len(STAT_NAMES)))
        paths = np.cumsum(rng.uniform(5, 15, n))
        eps.append(FitEpisode(stats, rates, paths, float(paths[np.argmax(rates >= 0.95)]), float(paths[-1])))
    classifier, table = fit(eps, 0.95, held_out=0.25, reach=0.9, seed=0, info={"checkpoint": "x"})
    good = [row["threshold"] for row in table if row["reached"] >= 0.9]
    assert good and classifier.threshold == min(good)
    assert classifier.info["fit_episodes"] == 45 and classifier.info["held_out_episodes"] == 15
    assert classifier.info["checkpoint"] == "x" and classifier.info["table"] == table
    # it learnt the rate: low for an unexplored map, high for an explored one
    low, high = classifier.probability(np.full((2, len(STAT_NAMES)), [[0.4], [1.0]]))
    assert low < 0.2 < 0.5 < high


@pytest.mark.parametrize("logit, stops", [(-30.0, False), (30.0, True)])
def test_the_classifier_decides_the_stop_and_the_policys_own_is_ignored(pointer_config, tmp_path, logit, stops):
    """A policy that always stops, run with a classifier: one that never says stop gives the
    episode of learned_stop=false, one that always does stops at the first decision."""
    checkpoint = always_stop_checkpoint(pointer_config, tmp_path)
    constant(logit).save(tmp_path / "stop.pt")
    grid_map = load_map(find_maps(pointer_config.maps)[0])
    method = make_method("pointer", checkpoint=checkpoint, stop_classifier=str(tmp_path / "stop.pt"))
    result = method.run(grid_map, [(5, 5)], SETTINGS, np.random.default_rng(0))
    if stops:
        assert result.steps == 1 and result.path_length == 0 and result.stop_reason == "terminal"
    else:
        ignored = make_method("pointer", checkpoint=checkpoint, learned_stop=False)
        reference = ignored.run(grid_map, [(5, 5)], SETTINGS, np.random.default_rng(0))
        assert result.steps > 1 and result.stop_reason != "terminal"
        assert (result.path_length, result.steps, result.targets) == (reference.path_length, reference.steps,
                                                                         reference.targets)


def test_stop_classifier_options_are_checked_when_the_method_is_made(tmp_path):
    with pytest.raises(StopClassifierError, match="no such stop classifier"):
        make_method("pointer", stop_classifier=str(tmp_path / "none.pt"))
    constant(0.0).save(tmp_path / "stop.pt")
    with pytest.raises(ValueError, match="cannot go with learned_stop=false"):
        make_method("pointer", stop_classifier=str(tmp_path / "stop.pt"), learned_stop=False)
    method = make_method("pointer", stop_classifier=str(tmp_path / "stop.pt"), stop_threshold=0.9)
    assert method.stop_rule.threshold == 0.9


def test_fit_stop_end_to_end_on_the_shipped_pointer(tmp_path, capsys):
    """Four fitting episodes of the shipped pointer: a file that loads, a threshold from the
    table; an existing file is kept without --force; an episode is the same every time."""
    checkpoint = str(REPO / "checkpoints" / "lags_pointer_ppo.pt")
    out = tmp_path / "stop.pt"
    assert main(["--checkpoint", checkpoint, "--out", str(out), "--episodes", "4", "--held-out", "0.5",
                 "--workers", "1"]) == 0
    classifier = load_stop_classifier(out)
    assert classifier.threshold in [row["threshold"] for row in classifier.info["table"]]
    assert classifier.info["fit_episodes"] == 2 and classifier.info["checkpoint"] == checkpoint
    before = out.read_bytes()
    capsys.readouterr()
    assert main(["--checkpoint", checkpoint, "--out", str(out), "--episodes", "4"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "exists; pass --force" in err and out.read_bytes() == before
    assert main(["--checkpoint", checkpoint, "--out", str(tmp_path / "x.pt"), "--robots", "1,9"]) == 2
    assert "--robots: expected a comma list of robot counts 1-8, got '1,9'" in capsys.readouterr().err
    a, b = _episode((checkpoint, 0, 1, 0.95, 1, (), 0.0)), _episode((checkpoint, 0, 1, 0.95, 1, (), 0.0))
    assert np.array_equal(a.stats, b.stats) and a.final_path == b.final_path
    assert a.rates[0] < 0.95 <= a.rates[-1] and np.all(np.diff(a.paths) > 0)


def test_fitting_episodes_draw_the_given_maps_for_their_share_and_the_stream_for_the_rest(capsys):
    """``--maps``/``--map-share``: episode i's map is one of the files with probability share, else
    stream map i, the same on every call; share 0 is the stream alone, share 1 the files alone."""
    from envs.map_stream import MapStream, MapStreamConfig
    from envs.maps import find_maps, load_map

    files = [str(p) for p in find_maps([REPO / "maps" / "train"])]
    stream = MapStream(MapStreamConfig(share=1.0), seed=0, lane=(7,))
    own = {f: load_map(f).occupied for f in files}

    def source(share, index):
        grid = episode_map(0, index, stream, files, share).occupied
        hits = [f for f, occupied in own.items() if occupied.shape == grid.shape and np.array_equal(occupied, grid)]
        if hits:
            return hits[0]
        assert np.array_equal(grid, stream.map_at(index).occupied)
        return "stream"

    half = [source(0.5, i) for i in range(40)]
    assert half == [source(0.5, i) for i in range(40)]
    assert 10 <= half.count("stream") <= 30 and len(set(half) - {"stream"}) >= 2
    assert {source(0.0, i) for i in range(10)} == {"stream"} and "stream" not in {source(1.0, i) for i in range(10)}
    assert main(["--checkpoint", str(REPO / "checkpoints" / "lags_pointer_ppo.pt"), "--out", "x.pt",
                 "--map-share", "0.3"]) == 2
    assert capsys.readouterr().err == "error: --map-share needs --maps and a share in [0, 1], got 0.3\n"
