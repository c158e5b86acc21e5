"""`bgloco eval-compare`: the paired (by seed) comparison of two `bgloco eval` results."""

from __future__ import annotations

import json
import math

import pytest

from bgloco.tools import cli
from bgloco.tools.eval_compare import compare, mcnemar_exact, wilson_interval


def _eval(path, successes: dict[int, bool], course="gap_0.3", robot="tello", planner="scripted", **extra):
    runs = [{"seed": s, "success": ok, "reason": "" if ok else "foot in gap"} for s, ok in successes.items()]
    path.write_text(json.dumps({"benchmark": "eval_courses", "robot": robot, "course": course,
                                "planner": planner, "runs": runs, **extra}))
    return str(path)


def test_wilson_interval_matches_the_closed_form():
    # p = 1/2, n = 16: centre 1/2, half-width z / (1 + z^2/n) * sqrt(1/(4n) + z^2/(4 n^2))
    z = 1.959963984540054
    half = z / (1 + z * z / 16) * math.sqrt(0.25 / 16 + z * z / (4 * 256))
    lo, hi = wilson_interval(8, 16)
    assert lo == pytest.approx(0.5 - half, abs=1e-12) and hi == pytest.approx(0.5 + half, abs=1e-12)
    assert 0.27 < lo < 0.29 and 0.71 < hi < 0.73
    lo, hi = wilson_interval(0, 30)
    assert lo == pytest.approx(0.0, abs=1e-12) and 0.10 < hi < 0.12   # 0 of 30 still allows 11 %
    assert wilson_interval(30, 30)[1] == pytest.approx(1.0, abs=1e-12)
    with pytest.raises(ValueError, match="within 0 .. n"):
        wilson_interval(5, 4)


def test_mcnemar_exact_is_the_binomial_tail_of_the_discordant_pairs():
    assert mcnemar_exact(0, 5) == pytest.approx(2 / 32)       # 5 of 5 one way: not yet < 0.05
    assert mcnemar_exact(0, 6) == pytest.approx(2 / 64)
    assert mcnemar_exact(1, 7) == pytest.approx(2 * 9 / 256)
    assert mcnemar_exact(7, 1) == mcnemar_exact(1, 7)
    assert mcnemar_exact(3, 3) == 1.0 and mcnemar_exact(0, 0) == 1.0


def test_runs_are_pooled_and_paired_by_seed(tmp_path):
    base = [_eval(tmp_path / "b0.json", {0: True, 1: False, 2: True, 3: False}),
            _eval(tmp_path / "b1.json", {4: True, 5: False, 9: True})]
    new = [_eval(tmp_path / "n0.json", {0: True, 1: True, 2: False, 3: True, 4: True, 5: True, 6: True})]
    r = compare(base, new, json_out=str(tmp_path / "cmp.json"))
    assert r["paired_seeds"] == 6
    assert r["pairs"]["both"] == {"count": 2, "seeds": [0, 4]}
    assert r["pairs"]["only_base"] == {"count": 1, "seeds": [2]}
    assert r["pairs"]["only_new"] == {"count": 3, "seeds": [1, 3, 5]}
    assert r["pairs"]["neither"]["count"] == 0
    assert r["left_out"] == {"base_only_seeds": [9], "new_only_seeds": [6]}
    assert r["base"]["successes"] == 3 and r["new"]["successes"] == 5 and r["difference"] == 2
    assert r["p_value"] == pytest.approx(mcnemar_exact(1, 3))
    assert r["verdict"].startswith("no evidence of a difference")
    written = json.loads((tmp_path / "cmp.json").read_text())
    assert written["pairs"] == r["pairs"] and "machine" in written


def test_a_clear_difference_is_called(tmp_path):
    base = _eval(tmp_path / "b.json", {s: s < 2 for s in range(16)})
    new = _eval(tmp_path / "n.json", {s: s < 12 for s in range(16)})
    r = compare([base], [new])
    assert r["p_value"] == pytest.approx(2 / 2 ** 10) and r["verdict"].startswith("new crosses more often")


def test_mismatched_or_unpaired_results_are_refused_with_the_field(tmp_path):
    gap = _eval(tmp_path / "g.json", {0: True})
    with pytest.raises(ValueError, match="course differs: base 'gap_0.3', new 'platform_0.15'"):
        compare([gap], [_eval(tmp_path / "p.json", {0: True}, course="platform_0.15")])
    with pytest.raises(ValueError, match="no seed on both sides"):
        compare([gap], [_eval(tmp_path / "g2.json", {5: True})])
    with pytest.raises(ValueError, match="seed 0 is in two files with different results"):
        compare([gap, _eval(tmp_path / "g3.json", {0: False})], [gap])
    with pytest.raises(ValueError, match="robot 'digit'"):
        compare([gap, _eval(tmp_path / "d.json", {1: True}, robot="digit")], [gap])
    (tmp_path / "r.json").write_text(json.dumps({"benchmark": "eval_courses", "robot": "tello", "course": "gap_0.3",
                                                 "planner": "scripted", "runs": [{"seed": 0}]}))
    with pytest.raises(ValueError, match=r"r\.json: runs\[0\] has no seed and success"):
        compare([str(tmp_path / "r.json")], [gap])
    (tmp_path / "x.json").write_text(json.dumps({"benchmark": "tick"}))
    with pytest.raises(ValueError, match="not a `bgloco eval --json` result"):
        compare([str(tmp_path / "x.json")], [gap])


def test_cli_prints_the_table_and_names_a_missing_file(tmp_path, capsys):
    base = _eval(tmp_path / "b.json", {0: True, 1: False})
    new = _eval(tmp_path / "n.json", {0: True, 1: True})
    assert cli.main(["eval-compare", "--base", base, "--new", new]) == 0
    out = capsys.readouterr().out
    assert "only new 1 [1]" in out and "no evidence of a difference" in out
    assert cli.main(["eval-compare", "--base", str(tmp_path / "none.json"), "--new", new]) == 2
    assert "--base" in capsys.readouterr().err


def test_the_settings_that_differ_are_named(tmp_path, capsys):
    cfg = {"mpc_period": 0.03, "mpc": {"toe_share": [0.0, 1.0], "q_f": 0.1}, "scripted": {"leap_reach": 0.6}}
    new_cfg = {**cfg, "mpc": {**cfg["mpc"], "toe_share": [0.1, 0.8]}}
    base = _eval(tmp_path / "b.json", {0: True}, machine={"commit": "aaaa"}, walk_config=cfg)
    new = _eval(tmp_path / "n.json", {0: False}, machine={"commit": "bbbb+changes"}, walk_config=new_cfg)
    r = compare([base], [new])
    assert r["settings"] == {"code": ["aaaa", "bbbb+changes"],
                             "walk_config": {"mpc.toe_share": [[0.0, 1.0], [0.1, 0.8]]}}
    assert cli.main(["eval-compare", "--base", base, "--new", new]) == 0
    out = capsys.readouterr().out
    assert "code: base aaaa, new bbbb+changes" in out and "mpc.toe_share [0.0, 1.0] -> [0.1, 0.8]" in out
    same = _eval(tmp_path / "s.json", {0: True}, machine={"commit": "aaaa"}, walk_config=cfg)
    assert compare([base], [same])["settings"]["walk_config"] == {}
    boxed = _eval(tmp_path / "k.json", {0: True}, machine={"commit": "aaaa"}, walk_config=cfg, carry_box_kg=2.0)
    assert compare([base], [boxed])["settings"]["walk_config"] == {"eval.carry_box_kg": [None, 2.0]}
    (tmp_path / "e.json").write_text(json.dumps({"benchmark": "eval_courses", "robot": "tello", "course": "gap_0.3",
                                                 "planner": "scripted", "runs": []}))
    with pytest.raises(ValueError, match="--new: its files hold no runs"):
        compare([base], [str(tmp_path / "e.json")])
    assert compare([base], [_eval(tmp_path / "o.json", {0: True})])["settings"]["walk_config"] is None
