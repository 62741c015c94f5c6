"""The learned gain (lags_rl.gain_model, lags_rl.fit_gain): belief patches against a loop over
cells, the prediction's bounds, saving and loading, the fit's CLI, and the rule reading it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from envs import BeamSensor, load_map
from lags_rl.config import load_config
from lags_rl.fit_gain import main as fit_gain
from lags_rl.gain_model import (GainModelError, GainModelInfo, GainNet, belief_patches, load_gain_model,
                                predict_gain, save_gain_model)
from lags_rl.lags_head import decision_head
from lags_rl.team_env import make_team_env, team_key

MAX_GAIN = float(BeamSensor(20.0, 720).max_gain)
INFO = GainModelInfo(radius=20, sensor_radius=20.0, sensor_beams=720, seed=0, episodes=0, samples=0,
                     holdout_r2=0.0, mi_r2=0.0)


def test_patches_are_the_belief_around_each_cell_outside_the_map_occupied():
    rng = np.random.default_rng(0)
    belief = torch.from_numpy(rng.choice([0.0, 0.5, 1.0], size=(9, 12)).astype(np.float32))
    points = torch.tensor([[0, 0], [8, 11], [4, 6], [2, 10]])
    got = belief_patches(belief, points, 3)
    assert got.shape == (4, 2, 7, 7)
    for n, (r, c) in enumerate(points.tolist()):
        for i in range(7):
            for j in range(7):
                rr, cc = r - 3 + i, c - 3 + j
                value = belief[rr, cc].item() if 0 <= rr < 9 and 0 <= cc < 12 else 1.0
                assert got[n, :, i, j].tolist() == [float(value == 0.5), float(value == 1.0)]


def constant_share(share: float) -> GainNet:
    """A net that predicts ``share`` x the MI (first layer reads the MI share only, ReLU, then x share)."""
    net = GainNet(20)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.head[0].weight[0, -1] = 1.0
        net.head[2].weight[0, 0] = share
    return net.eval()


def test_the_prediction_lies_between_0_and_the_mi():
    belief = torch.full((30, 30), 0.5)
    points = torch.tensor([[5, 5], [15, 20], [29, 0]])
    mi = torch.tensor([300.0, 120.0, 10.0])
    assert torch.allclose(predict_gain(constant_share(0.5), belief, points, mi, MAX_GAIN), 0.5 * mi)
    assert torch.equal(predict_gain(constant_share(3.0), belief, points, mi, MAX_GAIN), mi)  # never above the MI
    negative = constant_share(1.0)
    with torch.no_grad():
        negative.head[2].bias.fill_(-1.0)
    assert torch.equal(predict_gain(negative, belief, points, mi, MAX_GAIN), torch.zeros(3))
    assert predict_gain(negative, belief, points[:0], mi[:0], MAX_GAIN).shape == (0,)


def test_a_saved_model_loads_with_the_same_predictions_and_a_bad_file_is_one_line(tmp_path):
    net = GainNet(20)
    path = tmp_path / "gain.pt"
    save_gain_model(path, net, INFO)
    loaded, info = load_gain_model(path)
    assert info == INFO
    planes, share = torch.rand(5, 2, 41, 41).round(), torch.rand(5)
    with torch.no_grad():
        assert torch.equal(loaded(planes, share), net.eval()(planes, share))
    with pytest.raises(GainModelError, match="nowhere.pt: no such gain model file"):
        load_gain_model(tmp_path / "nowhere.pt")
    (tmp_path / "text.pt").write_text("not a model")
    with pytest.raises(GainModelError, match="text.pt: not a gain model file"):
        load_gain_model(tmp_path / "text.pt")
    torch.save({"model": {}}, tmp_path / "other.pt")
    with pytest.raises(GainModelError, match="other.pt: not a gain model file"):
        load_gain_model(tmp_path / "other.pt")


def test_fit_gain_writes_a_model_and_never_overwrites_one_silently(tmp_path, capsys):
    out = tmp_path / "gain.pt"
    assert fit_gain(["--out", str(out), "--episodes", "10", "--epochs", "1", "--seed", "3"]) == 0
    net, info = load_gain_model(out)
    assert info.samples > 100 and info.episodes == 10 and info.seed == 3 and info.radius == 20
    assert "held-out R^2" in capsys.readouterr().out
    before = out.read_bytes()
    with pytest.raises(SystemExit):
        fit_gain(["--out", str(out), "--episodes", "10"])
    assert "exists (pass --overwrite to replace it)" in capsys.readouterr().err
    assert out.read_bytes() == before


def test_the_rule_reads_the_learned_gain_where_it_read_the_mi(test_maps_dir):
    """LearnedGainView replaces the valid slots' MI by the prediction (here half the MI) and keeps
    the empty ones; with a model that predicts no gain the rule rejects every candidate's local
    score and drives to the nearest (eq. 13 at omega = 0)."""
    from lags_rl.methods.lags import LearnedGainView

    config = load_config(None, [f"maps=[{test_maps_dir / 'gen_60x80_s1_0.png'}]", "env.candidate_source=lattice",
                                "env.image_size=[60,80]"])
    env = make_team_env(config.maps, config, seed=0)
    obs, seen = env.reset(), []
    mi, mask = obs.get(team_key("observation", "candidate_mi")), obs.get(team_key("observation", "candidate_mask")).bool()
    LearnedGainView(constant_share(0.5), MAX_GAIN, seen.append)(obs.clone())
    got = seen[0].get(team_key("observation", "candidate_mi"))  # what the policy (then the rule) reads
    assert mask.sum() > 3 and torch.allclose(got[mask], 0.5 * mi[mask]) and (got[~mask] == mi[~mask]).all()
    zero = LearnedGainView(constant_share(0.0), MAX_GAIN, lambda t: t)(obs.clone())
    zero.set(("action", "omega"), torch.zeros(1))
    zero.set(("action", "stop"), torch.zeros(1))
    action = decision_head(config)(zero).get(team_key("action"))
    distance = obs.get(team_key("observation", "candidate_distance"))[0].masked_fill(~mask[0], float("inf"))
    assert action.item() == int(distance.argmin())
    env.close()


def test_lags_fixed_names_a_bad_gain_model_or_sensor_in_one_line(tmp_path, test_maps_dir):
    from lags_rl.methods import EpisodeSettings, make_method

    with pytest.raises(ValueError, match="lags-fixed: gain_model: .*nowhere.pt: no such gain model file"):
        make_method("lags-fixed", omega=0.0, gain_model=str(tmp_path / "nowhere.pt"))
    path = tmp_path / "gain.pt"
    save_gain_model(path, GainNet(20), INFO)
    method = make_method("lags-fixed", omega=0.0, source="lattice", gain_model=str(path))
    grid_map = load_map(test_maps_dir / "gen_60x80_s1_0.png")
    with pytest.raises(ValueError, match="fitted for a sensor of 20 cells and 720 beams, not 10 and 720"):
        method.run(grid_map, grid_map.random_start(np.random.default_rng(0)), EpisodeSettings(sensor_radius=10.0),
                   np.random.default_rng(0))
