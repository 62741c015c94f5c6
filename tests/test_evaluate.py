"""The evaluation command: outputs, reproducibility, workers, bad arguments."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from envs import GridMap
from kit import TRAIN_MAP
from lags_rl.evaluate import build_parser, evaluate, main, resolve
from lags_rl.evaluation import EvaluationError, episode_starts


def small_maps(tmp_path):
    folder = tmp_path / "maps"
    folder.mkdir(exist_ok=True)
    occ = np.ones((12, 30), dtype=bool)
    occ[1:11, 1:14] = False
    occ[1:11, 15:29] = False
    occ[5:8, 14] = False
    GridMap.from_array(occ, name="rooms").to_png(folder / "rooms.png")
    occ = np.ones((7, 40), dtype=bool)
    occ[1:6, 1:39] = False
    GridMap.from_array(occ, name="hall").to_png(folder / "hall.png")
    return folder


def run_eval(tmp_path, *extra, out="out"):
    args = build_parser().parse_args(
        ["--methods", "nf,ls", "--maps", str(small_maps(tmp_path)), "--episodes", "3", "--seed", "4",
         "--out", str(tmp_path / out), "--workers", "1", "--quiet", *extra]
    )
    return evaluate(args), tmp_path / out


def read_rows(folder):
    return [json.loads(line) for line in (folder / "episodes.jsonl").read_text().splitlines()]


def test_outputs_and_their_contents(tmp_path):
    summary, out = run_eval(tmp_path)
    rows = read_rows(out)
    assert len(rows) == 2 * 2 * 3  # methods x maps x episodes
    keys = {"method", "map", "episode", "start", "seed", "path_length", "explored_rate", "entropy_reduction",
            "efficiency", "path_length_to_95", "steps", "stop_reason", "decision_ms"}
    assert all(set(r) == keys for r in rows)
    assert all(r["stop_reason"] in ("terminal", "no_candidates", "max_steps") for r in rows)
    # every method got the same starts
    starts = {(r["map"], r["episode"]): r["start"] for r in rows if r["method"] == "nf"}
    assert all(starts[(r["map"], r["episode"])] == r["start"] for r in rows)
    with open(out / "summary.csv") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 4
    nf_rooms = [r for r in rows if r["method"] == "nf" and r["map"] == "rooms"]
    row = next(r for r in table if r["method"] == "nf" and r["map"] == "rooms")
    assert float(row["path_length"]) == pytest.approx(np.mean([r["path_length"] for r in nf_rooms]), abs=1e-3)
    assert float(row["ratio_to_nf_95"]) == pytest.approx(1.0)
    assert row["ratio_to_oracle_95"] == ""  # no oracle in this run
    for name in ("coverage.png", "paths_rooms.png", "paths_hall.png", "summary_by_size.csv"):
        assert (out / name).stat().st_size > 0
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".out.")]  # staging removed


def test_reference_ratio_and_end_over_95_are_ratios_of_sums(tmp_path):
    """--reference ls: each method's path to 95 % over ls's, summed over the episodes both reached
    it; end_over_95: the method's path at its end over its path to 95 %."""
    summary, out = run_eval(tmp_path, "--reference", "ls")
    rows = read_rows(out)
    with open(out / "summary.csv") as fh:
        table = {(r["method"], r["map"]): r for r in csv.DictReader(fh)}
    for name in ("rooms", "hall"):
        mine = {r["episode"]: r for r in rows if r["method"] == "nf" and r["map"] == name}
        ref = {r["episode"]: r for r in rows if r["method"] == "ls" and r["map"] == name}
        both = [e for e in mine if mine[e]["path_length_to_95"] is not None and ref[e]["path_length_to_95"]]
        assert both
        expected = sum(mine[e]["path_length_to_95"] for e in both) / sum(ref[e]["path_length_to_95"] for e in both)
        row = table[("nf", name)]
        assert float(row["ratio_to_reference_95"]) == pytest.approx(expected, abs=1e-4)
        assert float(table[("ls", name)]["ratio_to_reference_95"]) == pytest.approx(1.0)
        reached = [r for r in mine.values() if r["path_length_to_95"]]  # 0: the first scan saw 95 %
        end = sum(r["path_length"] for r in reached) / sum(r["path_length_to_95"] for r in reached)
        assert float(row["end_over_95"]) == pytest.approx(end, abs=1e-4) and end >= 1.0
    with open(out / "summary_pooled.csv") as fh:  # every map at once: one row per method
        pooled = {r["method"]: r for r in csv.DictReader(fh)}
    mine = {(r["map"], r["episode"]): r["path_length_to_95"] for r in rows if r["method"] == "nf"}
    ref = {(r["map"], r["episode"]): r["path_length_to_95"] for r in rows if r["method"] == "ls"}
    both = [k for k in mine if mine[k] is not None and ref[k]]
    assert {r["map"] for r in pooled.values()} == {"all"} and set(pooled) == {r["method"] for r in rows}
    assert float(pooled["nf"]["ratio_to_reference_95"]) == pytest.approx(
        sum(mine[k] for k in both) / sum(ref[k] for k in both), abs=1e-4)
    assert int(pooled["nf"]["episodes"]) == len(mine)
    low, high = float(pooled["nf"]["ratio_to_reference_95_low"]), float(pooled["nf"]["ratio_to_reference_95_high"])
    assert low <= float(pooled["nf"]["ratio_to_reference_95"]) <= high  # two maps resampled: an interval
    _, plain = run_eval(tmp_path, out="plain")
    with open(plain / "summary.csv") as fh:
        assert all(r["ratio_to_reference_95"] == "" for r in csv.DictReader(fh))
    with pytest.raises(EvaluationError, match="--reference: 'mi' is not among --methods"):
        run_eval(tmp_path, "--reference", "mi", out="bad")


def test_the_reference_ratios_interval_resamples_the_maps():
    """interval_over_maps: with three maps the 27 resamples of maps are each 1/27 > 2.5 % likely,
    so the 95 % percentile interval runs from the smallest per-map ratio to the largest; a map's
    episodes stay together (its ratio is of its sums); one map gives no interval."""
    from lags_rl.evaluation.summary import interval_over_maps

    pairs = [("a", 10.0, 10.0), ("a", 30.0, 10.0),  # map a: 40 / 20 = 2.0
             ("b", 9.0, 10.0),  # map b: 0.9
             ("c", 12.0, 10.0), ("c", None, 10.0), ("c", 5.0, None)]  # map c: 1.2 (unpaired episodes left out)
    low, high = interval_over_maps(pairs)
    assert low == pytest.approx(0.9) and high == pytest.approx(2.0)
    same = [(name, 1.5 * b, b) for name, b in (("a", 10.0), ("b", 20.0), ("c", 7.0))]
    assert interval_over_maps(same) == pytest.approx((1.5, 1.5))
    assert interval_over_maps([("a", 1.0, 2.0), ("a", 3.0, 2.0)]) == (None, None)
    assert interval_over_maps(pairs) == interval_over_maps(pairs)  # seeded
    rng = np.random.default_rng(1)  # twelve maps: the interval lies inside the per-map ratios, set by the draws
    many = [(f"map{i:02d}", float(a), 10.0) for i, a in enumerate(rng.uniform(5.0, 20.0, 12)) for _ in range(2)]
    shuffled = [many[i] for i in rng.permutation(len(many))]
    assert interval_over_maps(shuffled) == interval_over_maps(many)  # the rows' order does not move the draws


def test_same_seed_same_rows_and_workers_do_not_matter(tmp_path):
    _, one = run_eval(tmp_path, out="one")
    _, two = run_eval(tmp_path, "--workers", "2", out="two")
    strip = lambda rows: [{k: v for k, v in r.items() if k != "decision_ms"} for r in rows]  # noqa: E731
    assert strip(read_rows(one)) == strip(read_rows(two))
    _, other = run_eval(tmp_path, "--seed", "5", out="three")
    assert [r["start"] for r in read_rows(other)] != [r["start"] for r in read_rows(one)]


def test_explicit_starts(tmp_path):
    _, out = run_eval(tmp_path, "--starts", "5,3;2,2")
    assert [r["start"] for r in read_rows(out) if r["method"] == "nf" and r["map"] == "hall"] == [[5, 3], [2, 2], [5, 3]]


def test_starts_are_uniform_over_the_largest_component():
    occ = np.ones((6, 6), dtype=bool)
    occ[1:5, 1:5] = False
    m = GridMap.from_array(occ, name="box")
    starts = episode_starts(m, 200, 0, None)
    assert len(set(starts)) == 16 and all(m.largest_component()[s] for s in starts)
    assert episode_starts(m, 5, 0, None) == starts[:5]  # episode e's start does not depend on the count


@pytest.mark.parametrize(
    "args, message",
    [
        (["--methods", "nf,bogus"], "unknown method 'bogus'"),
        (["--maps", "EMPTY"], "has no .png maps"),
        (["--checkpoint", "MISSING"], "no such file"),
        (["--methods", "lags", "--checkpoint", "MISSING"], "no such file"),
        (["--checkpoint", "gs=x.pt"], "'gs' is not among --methods"),
        (["--methods", "lags-fixed", "--omega", "2"], "--omega must be in [0, 1]"),
        (["--methods", "lags-fixed:omega=2"], "omega must be in [0, 1]"),
        (["--methods", "lags-fixed:weight=0.5"], "lags-fixed has no option 'weight'"),
        (["--methods", "lags-fixed:omega"], "override 'omega': expected key=value"),
        (["--methods", "lags-fixed:omega=abc"], "omega: expected float, got 'abc'"),
        (["--methods", "lags-fixed:late_omega=1.5"], "late_omega must be in [0, 1]"),
        (["--methods", "lags-fixed:late_omega=0:switch_at=-1"], "switch_at must be in [0, 1]"),
        (["--methods", "nf:x=1"], "nf has no option 'x'"),
        (["--episodes", "0"], "--episodes"),
        (["--starts", "1;2"], "--starts"),
        (["--starts", "0,0"], "inside a wall"),
    ],
)
def test_bad_arguments_exit_nonzero_with_one_line_and_write_nothing(tmp_path, capsys, args, message):
    (tmp_path / "empty").mkdir()
    maps = small_maps(tmp_path)
    argv = ["--methods", "nf", "--maps", str(maps), "--episodes", "1", "--out", str(tmp_path / "out"), "--quiet", "--workers", "1"]
    argv += [str(tmp_path / "empty") if a == "EMPTY" else str(tmp_path / "nope.pt") if a == "MISSING" else a for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_command_line_end_to_end(tmp_path):
    maps = small_maps(tmp_path)
    result = subprocess.run(
        [sys.executable, "-m", "lags_rl.evaluate", "--methods", "nf,mi", "--maps", str(maps / "hall.png"),
         "--episodes", "2", "--out", str(tmp_path / "cli"), "--workers", "1", "--tensorboard", str(tmp_path / "tb")],
        capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert "| nf |" in result.stdout
    assert len(read_rows(tmp_path / "cli")) == 4
    assert list((tmp_path / "tb").rglob("events.out.tfevents*"))


def test_method_options_label_rows_and_reach_the_method(tmp_path):
    """``lags-fixed:omega=0`` and ``lags-fixed:omega=1`` are two methods of one run."""
    maps = small_maps(tmp_path)
    labels = ["lags-fixed:omega=0", "lags-fixed:omega=1"]
    argv = ["--methods", ",".join(labels), "--maps", str(maps / "hall.png"), "--episodes", "1",
            "--out", str(tmp_path / "out"), "--quiet", "--workers", "1", "--no-figures"]
    assert main(argv) == 0
    rows = read_rows(tmp_path / "out")
    assert sorted(r["method"] for r in rows) == labels
    args = build_parser().parse_args(argv)
    _, _, specs, _ = resolve(args)
    assert specs == {"lags-fixed:omega=0": ("lags-fixed", {"omega": 0}), "lags-fixed:omega=1": ("lags-fixed", {"omega": 1})}


def test_omega_schedule_switches_at_the_explored_rate(tmp_path):
    """switch_at=0: the late omega from the first decision; switch_at=1: the early one throughout."""
    from lags_rl.methods import EpisodeSettings, make_method

    maps = small_maps(tmp_path)
    settings = EpisodeSettings(sensor_radius=5, sensor_beams=120, max_steps=40)

    def paths(**options):
        out = []
        for name in ("rooms", "hall"):
            grid_map = GridMap.from_png(maps / f"{name}.png")
            for start in ((2, 2), (5, 20) if name == "rooms" else (3, 30)):
                result = make_method("lags-fixed", **options).run(grid_map, start, settings, np.random.default_rng(3))
                out.append(result.path_length)
        return out

    zero, one = paths(omega=0.0), paths(omega=1.0)
    assert zero != one  # the two weights really choose differently here
    assert paths(omega=1.0, late_omega=0.0, switch_at=0.0) == zero
    assert paths(omega=0.0, late_omega=1.0, switch_at=1.0) == zero
    assert paths(omega=0.0, late_omega=1.0, switch_at=0.0) == one


def test_common_random_numbers_remove_the_label_from_the_seed(tmp_path):
    """Two labels of one policy differ only by their draws; with the flag they give the same rows."""
    maps = small_maps(tmp_path)

    def rows(*extra, out):
        argv = ["--methods", "lags-fixed:omega=0,lags-fixed:omega=0.0", "--maps", str(maps), "--episodes", "4",
                "--seed", "1", "--out", str(tmp_path / out), "--quiet", "--workers", "1", "--no-figures", *extra]
        assert main(argv) == 0
        got = {}
        for r in read_rows(tmp_path / out):
            got.setdefault(r["method"], []).append((r["map"], r["episode"], r["path_length"], r["steps"]))
        return [sorted(v) for v in got.values()]

    a, b = rows(out="own")
    assert a != b  # by default each label draws its own BO points
    a, b = rows("--common-random-numbers", out="common")
    assert a == b


# ------------------------------------------------------------------ nothing is lost
from lags_rl.methods import METHODS, register_method  # noqa: E402
from lags_rl.methods.nf import NearestFrontier  # noqa: E402


@pytest.fixture()
def fragile_method():
    """``fragile``: nearest frontier that fails on the map "hall" (as a policy on a map it cannot
    take would), or is interrupted at its episode ``interrupt_at``."""

    @register_method("fragile")
    class Fragile(NearestFrontier):
        def __init__(self, interrupt_at: int = -1):
            self.interrupt_at = interrupt_at
            self.episodes = 0

        def run(self, grid_map, start, settings, rng):
            if grid_map.name == "hall":
                raise RuntimeError("mat1 and mat2 shapes cannot be multiplied (1x640 and 288x256)")
            if self.episodes == self.interrupt_at:
                raise KeyboardInterrupt
            self.episodes += 1
            return super().run(grid_map, start, settings, rng)

    yield "fragile"
    METHODS.pop("fragile")


def test_an_unwritable_out_fails_before_the_first_episode(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    assert main(["--methods", "nf", "--maps", str(small_maps(tmp_path)), "--episodes", "1", "--quiet",
                 "--workers", "1", "--out", str(tmp_path / "file" / "out")]) == 2
    assert "--out: cannot write to" in capsys.readouterr().err


def test_a_failing_method_map_pair_is_one_line_and_the_rest_is_kept(tmp_path, capsys, fragile_method):
    code = main(["--methods", f"nf,{fragile_method}", "--maps", str(small_maps(tmp_path)), "--episodes", "2",
                 "--quiet", "--workers", "1", "--no-figures", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 1
    assert "error: fragile on hall (episode 0): RuntimeError: mat1 and mat2 shapes cannot be multiplied" in err
    assert "2 episode(s) failed" in err
    rows = read_rows(tmp_path / "out")
    assert {(r["method"], r["map"]) for r in rows} == {("nf", "hall"), ("nf", "rooms"), ("fragile", "rooms")}
    assert len(rows) == 6 and (tmp_path / "out" / "summary.csv").exists()


def test_episodes_are_written_as_they_finish(tmp_path, fragile_method):
    args = build_parser().parse_args(["--methods", "fragile:interrupt_at=2", "--maps",
                                      str(small_maps(tmp_path) / "rooms.png"), "--episodes", "4", "--quiet",
                                      "--workers", "1", "--out", str(tmp_path / "out")])
    with pytest.raises(KeyboardInterrupt):
        evaluate(args)
    assert [r["episode"] for r in read_rows(tmp_path / "out")] == [0, 1]  # kept, though the run died


def test_rerunning_into_results_needs_resume_or_overwrite_and_resume_skips_what_is_there(tmp_path, capsys):
    full, full_out = run_eval(tmp_path, out="full")
    run_eval(tmp_path, "--episodes", "1", out="part")
    with pytest.raises(EvaluationError, match="already holds results.*--resume.*--overwrite"):
        run_eval(tmp_path, out="part")
    (tmp_path / "part" / "paths_stale.png").write_bytes(b"old figure")
    resumed, part_out = run_eval(tmp_path, "--resume", out="part")  # runs episodes 1 and 2 only
    strip = lambda rows: sorted((json.dumps({k: v for k, v in r.items() if k != "decision_ms"}, sort_keys=True)
                                 for r in rows))  # noqa: E731
    assert strip(read_rows(part_out)) == strip(read_rows(full_out))
    without_time = lambda path: [line.rsplit(",", 1)[0] for line in path.read_text().splitlines()]  # noqa: E731
    assert without_time(part_out / "summary.csv") == without_time(full_out / "summary.csv")
    assert not (part_out / "paths_stale.png").exists() and (part_out / "coverage.png").exists()
    again, _ = run_eval(tmp_path, "--overwrite", "--episodes", "1", out="part")
    assert len(read_rows(part_out)) == 4  # nf and ls on two maps, one episode each: the old ones are gone
    with pytest.raises(EvaluationError, match="--seed 4, not 5"):
        run_eval(tmp_path, "--resume", "--seed", "5", out="part")
    with pytest.raises(EvaluationError, match="was run with --max-steps 500, not 7"):
        run_eval(tmp_path, "--resume", "--max-steps", "7", out="part")
    with pytest.raises(EvaluationError, match="was run with --common-random-numbers off, not on"):
        run_eval(tmp_path, "--resume", "--common-random-numbers", out="part")
    assert len(read_rows(part_out)) == 4  # a refused resume runs and removes nothing


def test_episodes_cut_off_at_the_decision_cap_are_warned_about(tmp_path, capsys):
    assert main(["--methods", "nf", "--maps", str(small_maps(tmp_path) / "rooms.png"), "--episodes", "1",
                 "--max-steps", "1", "--quiet", "--workers", "1", "--no-figures", "--out", str(tmp_path / "o")]) == 0
    assert "warning: episodes of nf on rooms ended at the decision cap (--max-steps 1)" in capsys.readouterr().err
    assert main(["--methods", "nf", "--maps", str(small_maps(tmp_path) / "rooms.png"), "--episodes", "1",
                 "--quiet", "--workers", "1", "--no-figures", "--out", str(tmp_path / "p")]) == 0
    assert "decision cap" not in capsys.readouterr().err


# ------------------------------------------------------------------ options that would be ignored
def tiny_checkpoint(tmp_path, use_local: bool):
    """A 40x40, hidden-32 LAGS network (``scoring.use_local=true``) or GS one (false), untrained."""
    from lags_rl.config import load_config
    from lags_rl.learner import build_learner, save

    config = load_config(None, [f"maps=[{small_maps(tmp_path)}]", "env.image_size=[40, 40]", "model.hidden=32",
                                "env.candidate_source=frontier", f"scoring.use_local={str(use_local).lower()}",
                                "logger.eval_every=0"])
    path = tmp_path / ("lags_tiny.pt" if use_local else "gs_tiny.pt")
    save(path, build_learner(config), config, {"updates": 1, "frames": 8, "episodes": 0})
    return path


@pytest.mark.parametrize("method, use_local, message", [
    ("lags", False, "is a GS checkpoint (scoring.use_local=false); use --methods gs"),
    ("gs", True, "is a LAGS checkpoint (scoring.use_local=true); use --methods lags"),
])
@pytest.mark.parametrize("how", ["--checkpoint", "spec"])
def test_a_lags_checkpoint_is_not_evaluated_as_gs_nor_the_reverse(tmp_path, capsys, method, use_local, message, how):
    """Both are model.kind=lags networks: the stored scoring.use_local says which one was trained,
    and a mismatch stops before the first episode, in one line naming the file."""
    wrong, right = tiny_checkpoint(tmp_path, use_local), tiny_checkpoint(tmp_path, not use_local)
    label = method if how == "--checkpoint" else f"{method}:checkpoint={wrong}"
    given = ["--checkpoint", f"{method}={wrong}"] if how == "--checkpoint" else []
    argv = ["--methods", label, *given, "--maps", str(small_maps(tmp_path)), "--episodes", "1",
            "--out", str(tmp_path / "out"), "--quiet", "--workers", "1", "--no-figures", "--max-steps", "2"]
    assert main(argv) == 2
    assert capsys.readouterr().err.strip() == f"error: --methods: {label}: {wrong} {message}"
    assert not (tmp_path / "out").exists()
    args = build_parser().parse_args(["--methods", method, "--checkpoint", f"{method}={right}",
                                      "--maps", str(small_maps(tmp_path))])
    _, _, specs, _ = resolve(args)  # the matching checkpoint is taken
    assert specs[method][1]["checkpoint"] == str(right)


def test_the_shipped_lags_and_gs_checkpoints_match_their_methods(tmp_path):
    from lags_rl.methods.lags import SHIPPED

    if not ((SHIPPED / "lags.pt").is_file() and (SHIPPED / "gs.pt").is_file()):
        pytest.skip("the shipped checkpoints are not installed")
    args = build_parser().parse_args(["--methods", "lags,gs", "--maps", str(small_maps(tmp_path))])
    _, _, specs, _ = resolve(args)
    assert {label: options["checkpoint"] for label, (_, options) in specs.items()} == {
        "lags": str(SHIPPED / "lags.pt"), "gs": str(SHIPPED / "gs.pt")}
    swapped = build_parser().parse_args(["--methods", "lags", "--checkpoint", f"lags={SHIPPED / 'gs.pt'}",
                                         "--maps", str(small_maps(tmp_path))])
    with pytest.raises(EvaluationError, match="gs.pt is a GS checkpoint"):
        resolve(swapped)


@pytest.mark.parametrize("methods, message", [
    ("nf", "--omega: no method of --methods (nf) takes it; it is the constant weight of lags-fixed"),
    ("nf,mi,ls", "--omega: no method of --methods (nf, mi, ls) takes it"),
    ("nf,lags-fixed:omega=0", "--omega: every method of --methods that takes it sets its own (lags-fixed:omega=0)"),
])
def test_omega_is_refused_when_no_method_takes_it(tmp_path, capsys, methods, message):
    argv = ["--methods", methods, "--omega", "0.3", "--maps", str(small_maps(tmp_path)), "--episodes", "1",
            "--out", str(tmp_path / "out"), "--quiet", "--workers", "1", "--no-figures"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


def test_omega_reaches_every_method_that_takes_it(tmp_path):
    args = build_parser().parse_args(["--methods", "nf,lags-fixed,lags-fixed:omega=1,mr-lags", "--omega", "0.3",
                                      "--maps", str(small_maps(tmp_path))])
    _, _, specs, _ = resolve(args)
    assert {label: options.get("omega") for label, (_, options) in specs.items()} == {
        "nf": None, "lags-fixed": 0.3, "lags-fixed:omega=1": 1, "mr-lags": 0.3}


# ------------------------------------------------------------------ published numbers reproduce
BEFORE = Path(__file__).parent / "data" / "evaluation_before_the_library"
TEST_MAP = str(TRAIN_MAP.parents[1] / "test" / "gen_60x80_s1_0.png")


def drop_column(text: str, name: str) -> str:
    lines = [line.split(",") for line in text.splitlines()]
    i = lines[0].index(name)
    return "".join(",".join(cells[:i] + cells[i + 1:]) + "\n" for cells in lines)


@pytest.mark.parametrize("kind, argv, files", [
    ("single", ["--methods", "nf,ls,lags-fixed:omega=0,oracle-plain", "--episodes", "2"],
     ["summary.csv", "summary_by_size.csv"]),
    ("team", ["--robots", "1,2", "--methods", "mr-nf,mr-coordinated,mr-assign,mr-lags", "--episodes", "1"],
     ["summary_team.csv"]),
])
def test_an_evaluation_gives_the_episodes_and_summaries_of_the_code_before_the_library(tmp_path, kind, argv, files):
    """The stored files were written by the evaluation before it became a library and before the
    team rules took their one names (``decision_ms``, a wall time, left out): the same command,
    old method names included, gives the same episodes and summaries."""
    out = tmp_path / kind
    assert main([*argv, "--maps", TEST_MAP, "--seed", "3", "--workers", "1", "--quiet", "--no-figures",
                 "--out", str(out)]) == 0
    rows = [{k: v for k, v in r.items() if k != "decision_ms"} for r in read_rows(out)]
    assert rows == [json.loads(line) for line in (BEFORE / f"{kind}_episodes.jsonl").read_text().splitlines()]
    added = {"method,map,": ("ratio_to_reference_95_low", "ratio_to_reference_95_high"),  # columns gained since
             "method,robots,": ("ratio_to_reference_95", "ratio_to_reference_95_low", "ratio_to_reference_95_high")}
    for name in files:
        text = drop_column((out / name).read_text(), "decision_ms")
        for column in next((v for k, v in added.items() if text.startswith(k)), ()):
            text = drop_column(text, column)
        assert text == (BEFORE / f"{kind}_{name}").read_text(), name
