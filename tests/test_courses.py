"""Courses: generation, geometry, files, JSON round trip (bgloco.sim_harness.courses)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from bgloco.sim_harness import courses as C

DOCS = Path(__file__).resolve().parents[1] / "docs" / "courses.md"


def _levels(course):
    """Ground level after each segment."""
    out, level = [], 0.0
    for seg in course.segments:
        if isinstance(seg, C.PlatformUp):
            level += seg.height
        elif isinstance(seg, C.PlatformDown):
            level -= seg.height
        elif isinstance(seg, C.StairsUp):
            level += seg.num_steps * seg.rise
        elif isinstance(seg, C.StairsDown):
            level -= seg.num_steps * seg.rise
        out.append(level)
    return out


@pytest.mark.parametrize("purpose,count", [("validation", 3), ("training", 10)])
def test_generated_courses_are_valid(purpose, count):
    cfg = C.CourseGenConfig()
    for seed in range(40):
        c = C.generate(seed, purpose=purpose)
        segs = c.segments
        assert isinstance(segs[0], C.Flat) and segs[0].length == cfg.start_flat
        assert isinstance(segs[-1], C.Flat) and segs[-1].length == cfg.end_flat
        obstacles = [s for s in segs if s.kind != "flat"]
        assert len(obstacles) == count == len(c.obstacles)
        # obstacles alternate with flats of the configured spacing
        inner = segs[1:-1]
        assert [s.kind == "flat" for s in inner] == [i % 2 == 1 for i in range(len(inner))]
        for s in inner[1::2]:
            assert cfg.spacing[0] <= s.length <= cfg.spacing[1]
        for s in obstacles:
            if isinstance(s, C.Gap):
                assert cfg.gap_width[0] <= s.width <= cfg.gap_width[1] and s.depth == cfg.gap_depth
            elif isinstance(s, (C.PlatformUp, C.PlatformDown)):
                assert cfg.platform_height[0] <= s.height <= cfg.platform_height[1]
            else:
                assert cfg.stairs_steps[0] <= s.num_steps <= cfg.stairs_steps[1]
                assert cfg.stairs_rise[0] <= s.rise <= cfg.stairs_rise[1]
                assert cfg.stairs_run[0] <= s.run <= cfg.stairs_run[1]
        for level in _levels(c):
            assert cfg.level_min - 1e-9 <= level <= cfg.level_max + 1e-9
        assert c.length == pytest.approx(sum(s.extent for s in segs))


def test_generation_is_seed_deterministic_and_seeds_differ():
    assert C.generate(7) == C.generate(7)
    assert C.generate(7, purpose="training") == C.generate(7, purpose="training")
    assert len({C.generate(s).to_json().split('"segments"')[1] for s in range(20)}) == 20
    # every obstacle kind shows up across seeds
    kinds = {o.kind for s in range(30) for o in C.generate(s, purpose="training").obstacles}
    assert kinds == set(C.OBSTACLE_KINDS)


def test_generation_respects_kinds():
    cfg = C.CourseGenConfig(kinds=("gap",))
    assert {o.kind for o in C.generate(3, 10, cfg).obstacles} == {"gap"}
    with pytest.raises(ValueError, match="kinds"):
        C.CourseGenConfig(kinds=("lava",))


def test_height_profile_of_known_geometry():
    c = C.Course("t", (
        C.Flat(1.0), C.Gap(0.3, 1.0), C.Flat(1.0), C.PlatformUp(0.15), C.Flat(1.2),
        C.PlatformDown(0.15), C.Flat(0.5), C.StairsUp(3, 0.1, 0.3), C.Flat(0.4),
        C.StairsDown(3, 0.1, 0.3), C.Flat(1.0),
    ))
    probes = {
        -0.5: 0.0, 0.5: 0.0, 1.15: -1.0, 1.31: 0.0, 2.0: 0.0, 2.31: 0.15, 3.49: 0.15, 3.51: 0.0,
        4.05: 0.1, 4.35: 0.2, 4.65: 0.3, 5.25: 0.3, 5.45: 0.2, 5.75: 0.1, 6.05: 0.0, 100.0: 0.0,
    }
    xs = np.array(list(probes))
    want = np.array(list(probes.values()))
    np.testing.assert_allclose(c.height_at(xs), want, atol=1e-12)
    for x, h in probes.items():
        assert c.height_at(x) == pytest.approx(h)
        assert isinstance(c.height_at(x), float)
    assert c.height_at(xs.reshape(4, 4)).shape == (4, 4)
    np.testing.assert_array_equal(c.is_gap(xs), xs == 1.15)
    assert c.is_gap(1.15) is True and c.is_gap(1.0 - 1e-9) is False
    # the walking surface: a gap reads its rim
    assert c.support_height_at(1.15) == 0.0
    assert c.length == pytest.approx(1.0 + 0.3 + 1.0 + 1.2 + 0.5 + 0.9 + 0.4 + 0.9 + 1.0)
    kinds = [(o.kind, round(o.x_start, 9), round(o.x_end, 9)) for o in c.obstacles]
    assert kinds == [("gap", 1.0, 1.3), ("platform_up", 2.3, 2.3), ("platform_down", 3.5, 3.5),
                     ("stairs_up", 4.0, 4.9), ("stairs_down", 5.3, 6.2)]
    (gap,) = c.gaps
    assert (gap.x_start, gap.x_end, gap.rim, gap.bottom) == (1.0, 1.3, 0.0, -1.0)


def test_boxes_cover_the_course_and_merge_equal_neighbours():
    c = C.resolve("platform_0.15")
    boxes = c.boxes(1.0, 2.0)
    assert [b[2] for b in boxes] == [0.0, 0.15, 0.0]
    assert boxes[0][0] == -1.0 and boxes[-1][1] == pytest.approx(c.length + 2.0)
    for a, b in zip(boxes, boxes[1:]):
        assert a[1] == b[0]


@pytest.mark.parametrize("name", C.named_courses())
def test_named_courses_round_trip(name):
    c = C.resolve(name)
    assert c.name == name
    back = C.Course.from_json(c.to_json())
    assert back == c
    np.testing.assert_array_equal(back.heights, c.heights)


def test_generated_course_json_round_trip_is_exact():
    c = C.generate(11, purpose="training")
    text = c.to_json()
    assert C.Course.from_json(text) == c
    assert C.Course.from_json(text).to_json() == text


def test_shipped_test_courses_geometry():
    assert set(C.named_courses()) >= {"flat", "gap_0.3", "platform_0.15", "stairs_5x0.1"}
    assert C.resolve("flat").obstacles == ()
    (gap,) = C.resolve("gap_0.3").gaps
    assert gap.x_end - gap.x_start == pytest.approx(0.3) and gap.bottom == pytest.approx(-1.0)
    up, down = C.resolve("platform_0.15").obstacles
    assert (up.kind, down.kind) == ("platform_up", "platform_down")
    assert up.level_after == pytest.approx(0.15) and down.x_start - up.x_end == pytest.approx(1.2)
    s = C.resolve("stairs_5x0.1")
    up, down = s.obstacles
    assert s.segments[1] == C.StairsUp(5, 0.1, 0.3) and s.segments[3] == C.StairsDown(5, 0.1, 0.3)
    assert up.level_after == pytest.approx(0.5) and down.level_after == pytest.approx(0.0, abs=1e-12)


def test_toml_and_json_files_agree(tmp_path):
    c = C.resolve("stairs_5x0.1")
    f = tmp_path / "s.json"
    f.write_text(c.to_json())
    assert C.load_file(f) == c
    assert C.resolve(str(f)) == c


@pytest.mark.parametrize("segments,match", [
    ([{"kind": "flat", "length": 1.0}, {"kind": "gap", "width": -0.3}, {"kind": "flat", "length": 1}],
     r"segments\[1\] \(gap\).*width"),
    ([{"kind": "flat", "length": 1.0}, {"kind": "gap"}, {"kind": "flat", "length": 1}],
     r"segments\[1\] \(gap\)\.width: required"),
    ([{"kind": "flat", "length": 1.0}, {"kind": "stairs_up", "num_steps": 3, "rise": 0.1, "run": 0.3, "height": 1},
      {"kind": "flat", "length": 1}], r"segments\[1\] \(stairs_up\).*unknown key.*height"),
    ([{"kind": "flat", "length": 1.0}, {"kind": "stairs_up", "num_steps": 2.5, "rise": 0.1, "run": 0.3},
      {"kind": "flat", "length": 1}], r"segments\[1\] \(stairs_up\)\.num_steps"),
    ([{"kind": "flat", "length": 1.0}, {"kind": "ramp", "length": 1}], r"segments\[1\]\.kind = 'ramp'"),
    ([{"kind": "flat", "length": "far"}], r"segments\[0\] \(flat\)\.length"),
    ([{"kind": "gap", "width": 0.3}, {"kind": "flat", "length": 1}], r"segments\[0\] \(gap\): a course must begin"),
    ([{"kind": "flat", "length": 1}, {"kind": "platform_up", "height": 0.1}], r"segments\[1\] \(platform_up\): a course must end"),
])
def test_bad_files_name_segment_and_field(tmp_path, segments, match):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps({"segments": segments}))
    with pytest.raises(C.CourseError, match=match) as err:
        C.load_file(f)
    assert str(f) in str(err.value)


def test_bad_toml_and_unknown_course(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[[segments]\nkind = 'flat'\n")
    with pytest.raises(C.CourseError, match="not valid toml"):
        C.load_file(f)
    with pytest.raises(C.CourseError, match="not 'random', not a shipped course"):
        C.resolve("no_such_course")
    with pytest.raises(C.CourseError, match="unknown key"):
        C.Course.from_dict({"segments": [{"kind": "flat", "length": 1}], "obstacles": 3})


def test_random_resolves_to_a_validation_course():
    assert C.resolve("random", seed=4) == C.generate(4)
    assert len(C.resolve("random", seed=4).obstacles) == 3


def test_docs_example_parses():
    text = DOCS.read_text()
    blocks = re.findall(r"```toml\n(.*?)```", text, re.S)
    assert blocks, "docs/courses.md has no ```toml example"
    import tomllib

    for block in blocks:
        c = C.Course.from_dict(tomllib.loads(block))
        assert c.segments[0].kind == "flat"


def test_courses_module_is_pure_numpy():
    """The 2D training world imports it: no MuJoCo, no LCM."""
    import subprocess
    import sys

    code = "import sys; import bgloco.sim_harness.courses; print('mujoco' in sys.modules, 'lcm' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]
