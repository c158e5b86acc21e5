"""The adaptability experiment (bgloco.policies.adaptability, `bgloco eval-adapt`): the same start
state for every gap distance, a record that matches the env's own footholds, and the shipped
policy's behaviour the README's figure shows."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bgloco.daemon.gait import BgAction, Gait
from bgloco.policies import adaptability as A
from bgloco.policies.action import encode_action
from bgloco.policies.evaluate import SHIPPED_MODEL
from bgloco.policies.runtime import OnnxPolicy
from bgloco.tools import cli


def test_gap_course_puts_the_gap_where_asked():
    c = A.gap_course(1.2, 0.3)
    assert [round(o.x_start, 9) for o in c.obstacles] == [1.2] and abs(c.obstacles[0].x_end - 1.5) < 1e-9
    assert not c.is_gap(1.19) and c.is_gap(1.21) and c.is_gap(1.49) and not c.is_gap(1.51)
    with pytest.raises(ValueError, match="distance = 0"):
        A.gap_course(0.0)


def test_runs_share_the_start_state_and_record_the_env_footholds():
    """A fixed walking action (0.3 m strides): both distances start from one state, each step's
    footholds are the right foot's previous x plus the action's step lengths, and the walk ends
    with a foot off solid ground at the gap (the record says so)."""
    act = BgAction(0.5, 0.15, 0.3, Gait.WALK)
    a = np.asarray(encode_action(act), dtype=np.float32)
    runs = [A.run(lambda obs: a, d, max_steps=12) for d in (1.0, 1.6)]
    assert runs[0]["start"] == runs[1]["start"]
    for r in runs:
        prev = r["start"]["right_x"]
        for s in r["steps"]:
            assert abs(s["left_x"] - (prev + s["step_x_left"])) < 1e-9
            assert abs(s["right_x"] - (prev + s["step_x_right"])) < 1e-9
            assert s["gait"] == "walk"
            prev = s["right_x"]
        assert r["end"] == "a foot off solid ground" and not r["crossed"]
    assert len(runs[0]["steps"]) < len(runs[1]["steps"])   # the nearer gap is reached sooner


def test_shipped_policy_slows_and_shortens_its_steps_for_a_nearer_gap_then_leaps():
    """The seed paper's adaptability figure, in the 2D world: with the gap 0.3 m nearer the
    shipped policy's first step is slower and shorter; it leaps the gap both times."""
    pol = OnnxPolicy(str(SHIPPED_MODEL)).act
    near, far = (A.run(pol, d) for d in (1.2, 1.5))
    for r in (near, far):
        assert r["crossed"], A.summary(r)
        assert r["steps"][-1]["gait"] == "leap", A.summary(r)
    stride = lambda r: r["steps"][0]["right_x"] - r["start"]["right_x"]  # noqa: E731
    assert near["steps"][0]["v_des"] < far["steps"][0]["v_des"] - 0.1, (A.summary(near), A.summary(far))
    assert stride(near) < stride(far) - 0.1, (A.summary(near), A.summary(far))


def test_eval_adapt_command_writes_figure_and_json(tmp_path, capsys):
    png, out = tmp_path / "a.png", tmp_path / "a.json"
    assert cli.main(["eval-adapt", "--distances", "1.2", "1.5", "--plot", str(png), "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert png.stat().st_size > 10_000 and d["machine"] and [r["distance"] for r in d["runs"]] == [1.2, 1.5]
    assert "crossed" in capsys.readouterr().out
    assert cli.main(["eval-adapt", "--distances", "-1"]) == 2
    assert "--distances" in capsys.readouterr().err
    assert cli.main(["eval-adapt", "--gap", "0"]) == 2
    assert "--gap 0.0" in capsys.readouterr().err
