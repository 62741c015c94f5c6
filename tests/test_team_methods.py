"""Team methods (mr-*): they explore, they coordinate as documented, their team metrics, and the
team evaluation (``python -m lags_rl.evaluate --robots``) with its outputs and figures."""

from __future__ import annotations

import csv
import functools
import json

import matplotlib.pyplot as plt
import numpy as np
import pytest

from envs.task import team_starts
from kit import TEST_MAPS_DIR, room, two_rooms
from lags_rl.episode import path_length_to
from lags_rl.evaluate import main
from lags_rl.evaluation import episode_starts, team_episode_starts
from lags_rl.evaluation.summary import as_team_rows
from lags_rl.methods import METHODS, EpisodeSettings, is_team_method, make_method
from lags_rl.plots import scaling_figure

TEAM = ["mr-nf", "mr-coordinated", "mr-assign", "mr-lags", "mr-oracle"]
SMALL = EpisodeSettings(sensor_radius=6, sensor_beams=180)
small_map = functools.partial(two_rooms, 14, 30, name="team")


def starts_of(grid_map, n, seed=1):
    return team_starts(grid_map, n, np.random.default_rng(seed))


def test_team_methods_are_registered_and_marked():
    for name in TEAM:
        assert is_team_method(METHODS[name]), name
    assert not any(is_team_method(METHODS[name]) for name in ("nf", "mi", "ls", "oracle", "lags-fixed"))


@pytest.mark.parametrize("name", TEAM)
@pytest.mark.parametrize("robots", [1, 3])
def test_each_team_method_explores_the_small_map_fully(name, robots):
    grid_map = small_map()
    result = make_method(name).run(grid_map, starts_of(grid_map, robots), SMALL, np.random.default_rng(0))
    assert result.explored_rate == pytest.approx(1.0)
    assert result.stop_reason in ("no_candidates", "terminal")
    assert result.robots == robots and len(result.robot_path_lengths) == robots == len(result.robot_cells)
    assert result.steps <= SMALL.max_steps
    for cells, start in zip(result.robot_cells, starts_of(grid_map, robots)):
        assert tuple(cells[0]) == start
        assert grid_map.free[cells[:, 0], cells[:, 1]].all()  # never through a wall
        assert (np.abs(np.diff(cells, axis=0)).max(axis=1, initial=1) <= 1).all()  # 8-connected


def assert_metrics_consistent(result, oracle=False):
    assert max(result.robot_path_lengths) <= result.makespan + 1e-9  # a robot may wait, not hurry
    assert result.makespan <= result.path_length + 1e-9
    assert result.path_length == pytest.approx(sum(result.robot_path_lengths))
    for rate, value in ((0.95, result.makespan_to_95), (0.99, result.makespan_to_99)):
        if oracle:  # the tours planned for that coverage, or the reported 1.0 split's time trace
            assert value <= path_length_to(result.time_trace, rate) + 1e-9
        else:
            assert value == path_length_to(result.time_trace, rate)
    assert result.makespan_to_95 <= result.makespan_to_99 <= result.makespan + 1e-9
    times = [t for t, _ in result.time_trace]
    assert times == sorted(times) and times[-1] == pytest.approx(result.makespan)
    metrics = result.metrics()
    assert {k: metrics[k] for k in ("robots", "makespan", "makespan_to_95", "makespan_to_99")} == {
        "robots": result.robots, "makespan": result.makespan, "makespan_to_95": result.makespan_to_95,
        "makespan_to_99": result.makespan_to_99}
    assert metrics["robot_path_lengths"] == result.robot_path_lengths
    json.dumps(metrics)


@pytest.mark.parametrize("name", TEAM)
def test_makespan_is_at_most_the_total_path_and_comes_from_the_time_trace(name):
    grid_map = small_map()
    result = make_method(name).run(grid_map, starts_of(grid_map, 3, seed=2), SMALL, np.random.default_rng(0))
    assert_metrics_consistent(result, oracle=name == "mr-oracle")
    if name == "mr-oracle":  # robots at unit speed, no waiting: the makespan is the longest tour
        assert result.makespan == pytest.approx(max(result.robot_path_lengths))


def test_single_robot_results_fill_the_team_fields():
    grid_map = small_map()
    start = starts_of(grid_map, 1)[0]
    result = make_method("nf").run(grid_map, start, SMALL, np.random.default_rng(0))
    assert result.robots == 1 and result.makespan == result.path_length
    assert result.makespan_to_95 == result.path_length_to_95
    assert result.robot_path_lengths == [result.path_length]
    assert np.array_equal(result.robot_cells[0], result.driven_cells)
    oracle = make_method("oracle").run(grid_map, start, SMALL)
    assert oracle.robots == 1 and oracle.makespan == oracle.path_length and len(oracle.robot_cells) == 1


@pytest.mark.parametrize("grid_map, settings", [
    (small_map(), SMALL),
    (room(20, 26, name="open"), SMALL),
    (None, EpisodeSettings()),  # a test map with the default sensor
])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mr_nf_with_one_robot_is_nf(grid_map, settings, seed):
    from envs import load_map

    grid_map = grid_map if grid_map is not None else load_map(TEST_MAPS_DIR / "gen_60x80_s1_0.png")
    start = grid_map.random_start(np.random.default_rng(seed))
    alone = make_method("nf").run(grid_map, start, settings, np.random.default_rng(0))
    team = make_method("mr-nf").run(grid_map, [start], settings, np.random.default_rng(0))
    assert team.targets == alone.targets
    assert np.array_equal(team.driven_cells, alone.driven_cells)
    assert team.trace == alone.trace
    assert (team.path_length, team.steps, team.stop_reason, team.explored_rate) == (
        alone.path_length, alone.steps, alone.stop_reason, alone.explored_rate)
    assert team.makespan == alone.makespan and team.makespan_to_95 == alone.makespan_to_95


def test_mr_coordinated_with_one_robot_is_nearest_frontier():
    grid_map = small_map()
    start = starts_of(grid_map, 1)[0]
    alone = make_method("nf").run(grid_map, start, SMALL, np.random.default_rng(0))
    coordinated = make_method("mr-coordinated").run(grid_map, [start], SMALL, np.random.default_rng(0))
    assert coordinated.path_length == pytest.approx(alone.path_length)
    assert coordinated.explored_rate == alone.explored_rate


def test_mr_oracle_with_one_robot_is_the_oracle():
    grid_map = small_map()
    start = starts_of(grid_map, 1)[0]
    oracle = make_method("oracle").run(grid_map, start, SMALL)
    team = make_method("mr-oracle").run(grid_map, [start], SMALL, np.random.default_rng(0))
    assert team.path_length == pytest.approx(oracle.path_length)
    assert team.targets == oracle.targets
    assert team.makespan_to_95 <= oracle.path_length_to_95 + 1e-9  # its 0.95 tour (or a prefix of a longer one)


def record_targets(method):
    decisions = []
    method.hook = lambda world, targets: decisions.append((list(targets), [r.position for r in world.robots]))
    return decisions


@pytest.mark.parametrize("name", ["mr-assign", "mr-coordinated"])
@pytest.mark.parametrize("robots", [2, 4, 6])
@pytest.mark.parametrize("grid_map", [small_map(), room(18, 18, name="open")], ids=["two_rooms", "open"])
def test_two_robots_never_get_the_same_target(name, robots, grid_map):
    method = make_method(name)
    decisions = record_targets(method)
    result = method.run(grid_map, starts_of(grid_map, robots), SMALL, np.random.default_rng(0))
    assert result.explored_rate == pytest.approx(1.0)
    assert len(decisions) == result.steps
    for targets, positions in decisions:
        given = [t for t in targets if t is not None]
        assert len(given) == len(set(given)), targets
        assert all(t != p for t, p in zip(targets, positions))  # a target is somewhere to go
    if robots > 1:  # more robots than clusters happens (the start ring is one cluster): all got one
        assert all(t is not None for t in decisions[0][0])


def test_mr_assign_gives_every_robot_a_target_when_there_is_one_cluster():
    grid_map = room(30, 30, name="open")
    method = make_method("mr-assign")
    decisions = record_targets(method)
    method.run(grid_map, starts_of(grid_map, 4), SMALL, np.random.default_rng(0))
    first = decisions[0][0]
    assert len(set(first)) == 4  # the one ring of frontier around the start, four distinct cells
    spread = max(np.hypot(a[0] - b[0], a[1] - b[1]) for a in first for b in first)
    assert spread >= SMALL.sensor_radius  # second-best cells lie apart, not side by side


@pytest.mark.parametrize("shape", [(30, 30), (40, 60)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_more_robots_finish_no_later_on_an_open_map(shape, seed):
    grid_map = room(*shape, name="open")
    makespans = []
    for robots in (1, 2, 4):
        result = make_method("mr-assign").run(grid_map, starts_of(grid_map, robots, seed), SMALL,
                                              np.random.default_rng(0))
        assert result.explored_rate == pytest.approx(1.0)
        makespans.append(result.makespan)
    assert makespans[0] >= makespans[1] >= makespans[2], makespans


@pytest.mark.parametrize("source", ["bo", "frontier"])
def test_mr_lags_keeps_robots_off_their_teammates_targets(source):
    grid_map = room(30, 30, name="open")
    method = make_method("mr-lags", source=source)
    decisions = record_targets(method)
    result = method.run(grid_map, starts_of(grid_map, 3), SMALL, np.random.default_rng(0))
    assert result.explored_rate == pytest.approx(1.0)
    for targets, _ in decisions:
        given = [t for t in targets if t is not None]
        assert len(given) == len(set(given)), targets
    if source == "bo":  # 25 candidates each: all three go, and apart (the discount), not side by side
        first = decisions[0][0]
        assert all(t is not None for t in first)
        assert min(np.hypot(a[0] - b[0], a[1] - b[1]) for i, a in enumerate(first) for b in first[i + 1:]) >= 3


def test_team_starts_share_robot_0_with_the_single_robot_episode():
    grid_map = small_map()
    single = episode_starts(grid_map, 4, seed=3, starts=None)
    for n in (1, 2, 4):
        team = team_episode_starts(grid_map, n, 4, seed=3, starts=None)
        assert [cells[0] for cells in team] == single
        assert all(len(set(cells)) == n for cells in team)
        assert team == team_episode_starts(grid_map, n, 4, seed=3, starts=None)


# ------------------------------------------------------------------------------- evaluation
def tiny_maps(tmp_path):
    folder = tmp_path / "maps"
    folder.mkdir(exist_ok=True)
    two_rooms(10, 14, name="rooms").to_png(folder / "rooms.png")
    room(12, 16, name="hall").to_png(folder / "hall.png")
    return folder


def run_team_eval(tmp_path, *extra, methods=",".join(TEAM), robots="1,2,4", out="out"):
    argv = ["--methods", methods, "--maps", str(tiny_maps(tmp_path)), "--episodes", "2", "--seed", "4",
            "--out", str(tmp_path / out), "--workers", "1", "--quiet", "--sensor-radius", "5",
            "--sensor-beams", "180", "--figure-episodes", "1"]
    if robots is not None:
        argv += ["--robots", robots]
    assert main(argv + list(extra)) == 0
    return tmp_path / out


def test_evaluate_with_robots_writes_the_team_outputs(tmp_path):
    out = run_team_eval(tmp_path)
    rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(rows) == 5 * 3 * 2 * 2  # methods x robot counts x maps x episodes
    for row in rows:
        assert {"robots", "starts", "makespan", "makespan_to_95", "makespan_to_99", "path_length",
                "robot_path_lengths", "stop_reason"} <= set(row)
        assert len(row["starts"]) == row["robots"] == len(row["robot_path_lengths"])
        assert row["starts"][0] == row["start"]
        assert row["makespan"] <= row["path_length"] + 1e-9
    # the same starts for every method at a given N, robot 0 at the single-robot start
    starts = {(r["map"], r["episode"], r["robots"]): r["starts"] for r in rows if r["method"] == "mr-nf"}
    assert all(starts[(r["map"], r["episode"], r["robots"])] == r["starts"] for r in rows)
    first = {(r["map"], r["episode"]): r["start"] for r in rows if r["robots"] == 1}
    assert all(first[(r["map"], r["episode"])] == r["start"] for r in rows)
    with open(out / "summary_team.csv") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 5 * 3 * 2  # methods x robot counts x map sizes
    for row in table:
        if row["robots"] == "1":
            assert float(row["ratio_to_1_robot_95"]) == pytest.approx(1.0)
        if row["method"] == "mr-nf":
            assert float(row["ratio_to_mr_nf_95"]) == pytest.approx(1.0)
    nf_rooms = [r for r in rows if r["method"] == "mr-nf" and r["map"] == "rooms" and r["robots"] == 2]
    row = next(r for r in table if r["method"] == "mr-nf" and r["size"] == "12x31" and r["robots"] == "2")
    assert float(row["makespan_to_95"]) == pytest.approx(np.mean([r["makespan_to_95"] for r in nf_rooms]), abs=1e-3)
    for name in ("scaling.png", "paths_rooms_1robots.png", "paths_rooms_4robots.png", "paths_hall_2robots.png"):
        assert (out / name).stat().st_size > 0
    for name in ("summary.csv", "summary_by_size.csv", "coverage.png", "paths_rooms.png"):
        assert not (out / name).exists()  # no single-robot method in this run


def test_team_records_do_not_depend_on_workers_or_method_order(tmp_path):
    one = run_team_eval(tmp_path, methods="mr-nf,mr-assign", robots="2", out="one")
    two = run_team_eval(tmp_path, "--workers", "2", methods="mr-assign,mr-nf", robots="2", out="two")
    strip = lambda path: sorted(  # noqa: E731
        (json.dumps({k: v for k, v in json.loads(line).items() if k != "decision_ms"}, sort_keys=True)
         for line in (path / "episodes.jsonl").read_text().splitlines()))
    assert strip(one) == strip(two)


def test_single_robot_methods_beside_team_methods_with_one_robot(tmp_path):
    out = run_team_eval(tmp_path, methods="nf,mr-nf", robots="1")
    rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    nf = {(r["map"], r["episode"]): r for r in rows if r["method"] == "nf"}
    team = {(r["map"], r["episode"]): r for r in rows if r["method"] == "mr-nf"}
    assert "robots" not in next(iter(nf.values()))  # a single-robot record as without teams
    for key, row in nf.items():
        assert team[key]["start"] == row["start"] and team[key]["path_length"] == row["path_length"]
    assert (out / "summary.csv").exists() and (out / "summary_team.csv").exists()
    assert (out / "coverage.png").exists() and (out / "scaling.png").exists()


def test_team_methods_without_robots_run_one_robot(tmp_path):
    out = run_team_eval(tmp_path, "--no-figures", methods="mr-assign", robots=None)
    rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert {r["robots"] for r in rows} == {1}


@pytest.mark.parametrize("argv, message", [
    (["--methods", "nf,mi", "--robots", "1,2"], "--robots 1,2: mi: mi runs with one robot only (team sizes: 1), not 2"),
    (["--methods", "lags-fixed:late_omega=0.5", "--robots", "2"],
     "lags-fixed with 2 robot(s) has no option 'late_omega' (options: omega, source, teammate_penalty"),
    (["--methods", "mr-nf", "--robots", "0,2"], "--robots: expected robot counts from 1 to 8"),
    (["--methods", "mr-nf", "--robots", "two"], "--robots: expected robot counts"),
    (["--methods", "mr-coordinated:beta=-1"], "beta must be >= 0"),
])
def test_bad_team_arguments_exit_with_one_line(tmp_path, capsys, argv, message):
    args = ["--maps", str(tiny_maps(tmp_path)), "--episodes", "1", "--out", str(tmp_path / "out"), "--quiet",
            "--workers", "1", *argv]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_scaling_figure_has_one_line_per_method_and_one_panel_per_size(tmp_path):
    rows = [{"method": m, "robots": n, "size": size, "episodes": 3, "makespan_to_95": 100.0 / n * (1 + k / 10),
             "reached_95": 1.0 if n < 4 else 2 / 3}
            for k, m in enumerate(TEAM) for n in (1, 2, 4) for size in ("60x80", "95x95")]
    fig = scaling_figure(rows, TEAM)
    axes = [ax for ax in fig.axes if ax.get_title()]
    assert [ax.get_title() for ax in axes] == ["60x80 maps, 3 episodes per point", "95x95 maps, 3 episodes per point"]
    solid = [line for line in axes[0].get_lines() if line.get_label() in TEAM]
    assert [line.get_label() for line in solid] == TEAM
    assert list(solid[0].get_xdata()) == [1, 2, 4]
    assert [t.get_text() for t in fig.legends[0].get_texts()][:5] == TEAM
    fig.savefig(tmp_path / "scaling.png")
    plt.close(fig)
    assert (tmp_path / "scaling.png").stat().st_size > 0


# ------------------------------------------------------------------ one name, every team size
def episode_rows(out):
    return [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]


def without(rows, *keys):
    return [{k: v for k, v in r.items() if k not in keys} for r in rows]


@pytest.mark.parametrize("new, old", [("nf", "mr-nf"), ("coordinated", "mr-coordinated"), ("assign", "mr-assign"),
                                      ("lags-fixed:omega=0", "mr-lags"), ("oracle", "mr-oracle")])
def test_a_rule_with_n_robots_under_its_one_name_is_its_old_team_method(tmp_path, new, old):
    """``nf --robots 2,3`` runs the team rule that was ``mr-nf`` (the same episodes, step for step:
    with common random numbers even a rule that draws, mr-lags, makes the same draws)."""
    out = run_team_eval(tmp_path, "--no-figures", "--common-random-numbers", methods=f"{new},{old}", robots="2,3")
    rows = episode_rows(out)
    mine = [r for r in rows if r["method"] == new]
    theirs = [r for r in rows if r["method"] == old]
    assert len(mine) == len(theirs) == 2 * 2 * 2  # maps x robot counts x episodes
    assert without(mine, "method", "decision_ms") == without(theirs, "method", "decision_ms")


def test_one_robot_under_a_new_name_runs_alone_and_with_more_robots_as_a_team(tmp_path):
    """``nf --robots 1,2``: the one-robot episodes are nf's own (as without --robots: the same rows
    in summary.csv), the two-robot ones team episodes from the team starts."""
    out = run_team_eval(tmp_path, "--no-figures", methods="nf,mr-nf", robots="1,2")
    rows = episode_rows(out)
    alone = [r for r in rows if r["method"] == "nf" and "robots" not in r]
    assert len(alone) == 4 and {r["robots"] for r in rows if r["method"] == "nf" and "robots" in r} == {2}
    plain = run_team_eval(tmp_path, "--no-figures", methods="nf", robots=None, out="plain")
    assert without(alone, "decision_ms") == without(episode_rows(plain), "decision_ms")
    team = {(r["map"], r["episode"]): r for r in rows if r["method"] == "mr-nf" and r["robots"] == 1}
    for r in alone:  # nf with one robot is the old mr-nf with one robot, step for step
        assert team[(r["map"], r["episode"])]["path_length"] == r["path_length"]
    nf2 = without([r for r in rows if r["method"] == "nf" and r.get("robots") == 2], "method", "decision_ms")
    assert nf2 == without([r for r in rows if r["method"] == "mr-nf" and r["robots"] == 2], "method", "decision_ms")


def time_to_95(row):
    """A row's makespan to 95 %; alone, its path to 95 %."""
    return row.get("makespan_to_95", row["path_length_to_95"])


def ratio(group, reference):
    """Sum of the group's times to 95 % over the reference's, over the episodes where both reached
    it after moving (a reference of 0: the first scan saw 95 %)."""
    pairs = [(time_to_95(r), reference[(r["map"], r["episode"])]) for r in group]
    pairs = [(a, b) for a, b in pairs if a is not None and b]
    return sum(a for a, _ in pairs) / sum(b for _, b in pairs)


def test_the_summary_by_robots_holds_every_episode_and_one_robot_makespan_is_the_path(tmp_path):
    out = run_team_eval(tmp_path, "--no-figures", methods="nf,coordinated", robots="1,2")
    rows = episode_rows(out)
    with open(out / "summary_by_robots.csv") as fh:
        table = {(r["method"], int(r["robots"]), r["size"]): r for r in csv.DictReader(fh)}
    from envs import load_map

    sizes = {p.stem: f"{m.height}x{m.width}" for p in (tmp_path / "maps").glob("*.png") for m in [load_map(p)]}
    assert set(table) == {(m, n, s) for m in ("nf", "coordinated") for n in (1, 2) for s in sizes.values()}
    for (method, robots, size), row in table.items():
        group = [r for r in rows if r["method"] == method and r.get("robots", 1) == robots and sizes[r["map"]] == size]
        assert int(row["episodes"]) == len(group) == 2
        assert float(row["path_length"]) == pytest.approx(np.mean([r["path_length"] for r in group]), abs=1e-4)
        if robots == 1:  # alone: time is path
            assert row["makespan"] == row["path_length"]
            assert row["makespan_to_95"] == row["path_length_to_95"]
            assert float(row["ratio_to_1_robot_95"]) == pytest.approx(1.0)
        else:  # the ratio to the method's own one-robot episodes, a ratio of sums
            one = {(r["map"], r["episode"]): r["path_length_to_95"] for r in rows
                   if r["method"] == method and "robots" not in r}
            assert float(row["ratio_to_1_robot_95"]) == pytest.approx(ratio(group, one), abs=1e-4)
        nf = {(r["map"], r["episode"]): time_to_95(r) for r in rows if r["method"] == "nf" and r.get("robots", 1) == robots}
        assert float(row["ratio_to_nf_95"]) == pytest.approx(ratio(group, nf), abs=1e-4)
    with open(out / "summary.csv") as fh:  # the one-robot episodes, as without --robots
        assert {r["method"] for r in csv.DictReader(fh)} == {"nf", "coordinated"}
    with open(out / "summary_team.csv") as fh:  # the team episodes
        assert {int(r["robots"]) for r in csv.DictReader(fh)} == {2}


def test_every_method_declares_its_team_sizes():
    from lags_rl.methods import DEPRECATED, describe_sizes, method_class, team_sizes

    expected = {"nf": "1-8", "coordinated": "1-8", "assign": "1-8", "lags-fixed": "1-8", "oracle": "1-8",
                "pointer": "1-8", "teacher": "1-8", "mi": "1", "ls": "1", "lags": "1", "gs": "1", "oracle-plain": "1"}
    assert {n: describe_sizes(team_sizes(n)) for n in METHODS if n not in DEPRECATED} == expected
    assert all(METHODS[n].name == n for n in expected)  # a class keeps its own name beside its old aliases
    assert method_class("nf", 1).__name__ == "NearestFrontier" and method_class("nf", 4).__name__ == "TeamNearestFrontier"
    assert method_class("mr-nf", 1).__name__ == "TeamNearestFrontier"  # an old name runs as it always did
    assert make_method("lags-fixed", 3).omega == 0.5  # the rule's own default with any team size
    assert make_method("mr-lags").omega == 0.0
    with pytest.raises(ValueError, match=r"^ls runs with one robot only \(team sizes: 1\), not 2$"):
        make_method("ls", 2)


def test_old_names_print_one_deprecation_line_each_naming_the_new_spelling(tmp_path, capsys):
    run_team_eval(tmp_path, "--no-figures", methods="mr-nf,mr-assign:spacing=3,nf", robots="1")
    lines = [line for line in capsys.readouterr().err.splitlines() if "old name" in line]
    assert lines == [
        "warning: --methods mr-nf: mr-nf is an old name, kept so that published commands run unchanged; its new "
        "spelling is nf (with --robots N for a team)",
        "warning: --methods mr-assign:spacing=3: mr-assign is an old name, kept so that published commands run "
        "unchanged; its new spelling is assign:spacing=3 (with --robots N for a team)",
    ]


def test_team_summaries_give_the_ratio_to_the_reference_with_as_many_robots(tmp_path):
    """--reference with --robots: ratio_to_reference_95 is the ratio of sums of makespans to 95 %
    over the episodes where both reached it, against the reference with the same robot count."""
    out = run_team_eval(tmp_path, "--reference", "mr-nf", methods="mr-nf,mr-assign", robots="1,2")
    rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    nf = {(r["map"], r["episode"], r["robots"]): r["makespan_to_95"] for r in rows if r["method"] == "mr-nf"}
    for name in ("summary_team.csv", "summary_by_robots.csv"):
        with open(out / name) as fh:
            table = list(csv.DictReader(fh))
        assert table and all(row["ratio_to_reference_95"] for row in table)
        for row in table:
            mine = [r for r in rows if r["method"] == row["method"] and r["robots"] == int(row["robots"])
                    and (r["map"] == "rooms") == (row["size"] == "12x31")]
            pairs = [(r["makespan_to_95"], nf[(r["map"], r["episode"], r["robots"])]) for r in mine]
            pairs = [(a, b) for a, b in pairs if a is not None and b]
            assert float(row["ratio_to_reference_95"]) == pytest.approx(sum(a for a, _ in pairs) / sum(b for _, b in pairs),
                                                                    abs=1e-4)  # the csv keeps 4 decimals
            assert row["ratio_to_reference_95_low"] == ""  # one map per size class: no interval
    assigned = [r for r in table if r["method"] == "mr-assign" and r["robots"] == "2"]
    assert any(abs(float(r["ratio_to_reference_95"]) - 1.0) > 1e-6 for r in assigned)  # not the reference itself


def test_the_pooled_team_summary_is_the_ratio_of_sums_over_every_map(tmp_path):
    """summary_by_robots_pooled.csv: one row per (method, robot count) over both size classes at
    once, its ratio the ratio of sums over all their episodes, its interval over the two maps."""
    out = run_team_eval(tmp_path, "--no-figures", "--reference", "nf", methods="nf,assign", robots="1,2")
    rows = as_team_rows({"row": r} for r in episode_rows(out))
    with open(out / "summary_by_robots.csv") as fh:
        by_size = list(csv.DictReader(fh))
    with open(out / "summary_by_robots_pooled.csv") as fh:
        pooled = {(r["method"], int(r["robots"])): r for r in csv.DictReader(fh)}
    assert len({r["size"] for r in by_size}) == 2  # two size classes to pool
    assert set(pooled) == {(m, n) for m in ("nf", "assign") for n in (1, 2)}
    nf = {(r["map"], r["episode"], r["robots"]): r["makespan_to_95"] for r in rows if r["method"] == "nf"}
    for (method, robots), row in pooled.items():
        assert row["size"] == "all"
        group = [r for r in rows if r["method"] == method and r["robots"] == robots]
        assert int(row["episodes"]) == len(group) == sum(int(r["episodes"]) for r in by_size
                                                         if r["method"] == method and int(r["robots"]) == robots)
        assert float(row["path_length"]) == pytest.approx(np.mean([r["path_length"] for r in group]), abs=1e-4)
        pairs = [(r["makespan_to_95"], nf[(r["map"], r["episode"], robots)]) for r in group]
        pairs = [(a, b) for a, b in pairs if a is not None and b]
        assert float(row["ratio_to_reference_95"]) == pytest.approx(sum(a for a, _ in pairs) / sum(b for _, b in pairs),
                                                                abs=1e-4)
        if method == "assign" and len({r["map"] for r in group}) == 2:  # the interval resamples the two maps
            assert float(row["ratio_to_reference_95_low"]) <= float(row["ratio_to_reference_95"]) <= \
                float(row["ratio_to_reference_95_high"])
