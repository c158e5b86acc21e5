"""Courses: the one terrain description of the harness, the height-map
emulation, the judge and the 2D training world (pure numpy, no MuJoCo).

A course is a sequence of segments along world +x, starting at x = 0 at ground
level z = 0. Each segment starts where the previous one ends and at the
ground level the previous one left:

    kind            fields                     x-extent            ground level
    flat            length                     length              unchanged
    gap             width, depth               width               a hole: its bottom is depth below the rim;
                                                                   after it the level is unchanged
    platform_up     height                     0 (a vertical face) rises by height
    platform_down   height                     0 (a vertical face) drops by height
    stairs_up       num_steps, rise, run       num_steps * run     num_steps treads, each rise higher
                                                                   than the one before (the first tread
                                                                   already rise above the start level)
    stairs_down     num_steps, rise, run       num_steps * run     the same, each tread rise lower

A raised platform is `platform_up`, a flat (its top), `platform_down`. Before
x = 0 the ground continues at level 0, after the end at the last level.
Every course begins and ends with a flat (the robot starts on the first one).
The file format (TOML or JSON) is documented in docs/courses.md.

Generated courses (`generate`) follow the seed paper: obstacles drawn among the
kinds, adjacent obstacles 1-1.5 m apart; 10 obstacles for training, 3 for
validation (`bgloco harness --course random --seed N`).
"""

from __future__ import annotations

import bisect
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Literal, Union

import numpy as np

from bgloco.tools import typed_config
from bgloco.tools.typed_config import ConfigError

COURSES_DIR = Path(__file__).resolve().parent / "courses"
"""Named courses shipped with the harness (`<name>.toml`)."""


class CourseError(ValueError):
    """A course description is invalid; the message names the segment index, kind and field."""


# --------------------------------------------------------------------------- segments


def _positive(obj, *names):
    for name in names:
        value = getattr(obj, name)
        if not value > 0:
            raise ValueError(f"{name} = {value!r} must be > 0")


@dataclass(frozen=True)
class Flat:
    """Level ground."""

    kind: ClassVar[str] = "flat"
    length: float  # m, along x (> 0)

    def __post_init__(self):
        _positive(self, "length")

    @property
    def extent(self) -> float:
        """Length along x, m."""
        return self.length


@dataclass(frozen=True)
class Gap:
    """A hole you can fall through; it reads (and its MuJoCo floor lies at) its bottom."""

    kind: ClassVar[str] = "gap"
    width: float  # m, along x (> 0)
    depth: float = 1.0  # m, from the rim down to the bottom (> 0)

    def __post_init__(self):
        _positive(self, "width", "depth")

    @property
    def extent(self) -> float:
        return self.width


@dataclass(frozen=True)
class PlatformUp:
    """A vertical step up (the front face of a platform)."""

    kind: ClassVar[str] = "platform_up"
    height: float  # m (> 0)

    def __post_init__(self):
        _positive(self, "height")

    @property
    def extent(self) -> float:
        return 0.0


@dataclass(frozen=True)
class PlatformDown:
    """A vertical step down (the back face of a platform)."""

    kind: ClassVar[str] = "platform_down"
    height: float  # m (> 0)

    def __post_init__(self):
        _positive(self, "height")

    @property
    def extent(self) -> float:
        return 0.0


@dataclass(frozen=True)
class StairsUp:
    """`num_steps` treads of `run`, each `rise` above the one before."""

    kind: ClassVar[str] = "stairs_up"
    num_steps: int  # number of treads (>= 1)
    rise: float  # m, height of each step (> 0)
    run: float  # m, depth of each tread along x (> 0)

    def __post_init__(self):
        _positive(self, "num_steps", "rise", "run")

    @property
    def extent(self) -> float:
        return self.num_steps * self.run


@dataclass(frozen=True)
class StairsDown:
    """`num_steps` treads of `run`, each `rise` below the one before."""

    kind: ClassVar[str] = "stairs_down"
    num_steps: int  # number of treads (>= 1)
    rise: float  # m, height of each step (> 0)
    run: float  # m, depth of each tread along x (> 0)

    def __post_init__(self):
        _positive(self, "num_steps", "rise", "run")

    @property
    def extent(self) -> float:
        return self.num_steps * self.run


Segment = Union[Flat, Gap, PlatformUp, PlatformDown, StairsUp, StairsDown]
SEGMENT_TYPES: dict[str, type] = {
    t.kind: t for t in (Flat, Gap, PlatformUp, PlatformDown, StairsUp, StairsDown)
}
"""Segment kind -> its dataclass."""
OBSTACLE_KINDS = ("gap", "platform_up", "platform_down", "stairs_up", "stairs_down")
"""Every kind but flat is an obstacle."""


def segment_to_dict(seg: Segment) -> dict:
    """{"kind": ..., field: value, ...} (the file format of one segment)."""
    return {"kind": seg.kind, **typed_config.to_dict(seg)}


def segment_from_dict(data: dict, index: int) -> Segment:
    """One segment from its file form; errors name `segments[index] (kind)` and the field."""
    if not isinstance(data, dict):
        raise CourseError(f"segments[{index}]: expected a table, got {data!r}")
    kind = data.get("kind")
    if kind not in SEGMENT_TYPES:
        raise CourseError(
            f"segments[{index}].kind = {kind!r}: not one of {sorted(SEGMENT_TYPES)}"
        )
    fields = {k: v for k, v in data.items() if k != "kind"}
    try:
        return typed_config.from_dict(SEGMENT_TYPES[kind], fields, path=f"segments[{index}] ({kind})")
    except ConfigError as exc:
        raise CourseError(str(exc)) from None


# --------------------------------------------------------------------------- course


@dataclass(frozen=True)
class Obstacle:
    """One non-flat segment: where it is along x and what it is (for the judge and breakdowns)."""

    index: int  # segment index in the course
    kind: str  # segment kind (one of OBSTACLE_KINDS)
    x_start: float  # m, world x where it begins
    x_end: float  # m, world x where it ends (== x_start for a platform face)
    level_before: float  # m, ground level just before it
    level_after: float  # m, ground level just after it


@dataclass(frozen=True)
class GapSpan:
    """A gap's x-extent and rim level (world frame, m)."""

    x_start: float
    x_end: float
    rim: float  # ground level on both sides, m
    bottom: float  # z of the bottom, m


@dataclass(frozen=True)
class Course:
    """A validated course; its piecewise-constant height profile is built once.

    The profile is `edges` (n+1 increasing x, m) and `heights` (n, m): the
    ground is at heights[i] on [edges[i], edges[i+1]); gap intervals read
    their bottom and are flagged in `gap_mask`.
    """

    name: str
    segments: tuple[Segment, ...]
    edges: np.ndarray = field(init=False, repr=False, compare=False)
    heights: np.ndarray = field(init=False, repr=False, compare=False)
    gap_mask: np.ndarray = field(init=False, repr=False, compare=False)
    obstacles: tuple[Obstacle, ...] = field(init=False, repr=False, compare=False)
    gaps: tuple[GapSpan, ...] = field(init=False, repr=False, compare=False)
    _rims: np.ndarray = field(init=False, repr=False, compare=False)
    _edges_list: list = field(init=False, repr=False, compare=False)
    _heights_list: list = field(init=False, repr=False, compare=False)
    _rims_list: list = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        segs = tuple(self.segments)
        object.__setattr__(self, "segments", segs)
        if len(segs) < 1:
            raise CourseError(f"course {self.name!r}: has no segments")
        for i, seg in enumerate(segs):
            if type(seg) not in SEGMENT_TYPES.values():
                raise CourseError(f"segments[{i}]: {seg!r} is not a segment")
        if not isinstance(segs[0], Flat):
            raise CourseError(f"segments[0] ({segs[0].kind}): a course must begin with a flat")
        if not isinstance(segs[-1], Flat):
            raise CourseError(
                f"segments[{len(segs) - 1}] ({segs[-1].kind}): a course must end with a flat"
            )
        edges, heights, gap, rims, obstacles, gaps = [0.0], [], [], [], [], []
        x, level = 0.0, 0.0
        for i, seg in enumerate(segs):
            before, x0 = level, x
            if isinstance(seg, Flat):
                x += seg.length
                edges.append(x), heights.append(level), gap.append(False), rims.append(level)
            elif isinstance(seg, Gap):
                gaps.append(GapSpan(x, x + seg.width, level, level - seg.depth))
                x += seg.width
                edges.append(x), heights.append(level - seg.depth), gap.append(True), rims.append(level)
            elif isinstance(seg, (PlatformUp, PlatformDown)):
                level += seg.height if isinstance(seg, PlatformUp) else -seg.height
            else:
                sign = 1.0 if isinstance(seg, StairsUp) else -1.0
                for k in range(1, seg.num_steps + 1):
                    level = before + sign * k * seg.rise
                    x = x0 + k * seg.run
                    edges.append(x), heights.append(level), gap.append(False), rims.append(level)
            if seg.kind != "flat":
                obstacles.append(Obstacle(i, seg.kind, x0, x, before, level))
        object.__setattr__(self, "edges", np.array(edges))
        object.__setattr__(self, "heights", np.array(heights))
        object.__setattr__(self, "gap_mask", np.array(gap, dtype=bool))
        object.__setattr__(self, "obstacles", tuple(obstacles))
        object.__setattr__(self, "gaps", tuple(gaps))
        object.__setattr__(self, "_rims", np.array(rims))
        object.__setattr__(self, "_edges_list", list(edges))
        object.__setattr__(self, "_heights_list", list(heights))
        object.__setattr__(self, "_rims_list", list(rims))
        for a in (self.edges, self.heights, self.gap_mask, self._rims):
            a.flags.writeable = False

    # ---- geometry

    @property
    def length(self) -> float:
        """x of the course end (end of the last flat), m."""
        return float(self.edges[-1])

    @property
    def end_level(self) -> float:
        """Ground level after the end, m."""
        return float(self.heights[-1])

    def _interval(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        i = np.searchsorted(self.edges, x, side="right") - 1
        return np.clip(i, 0, len(self.heights) - 1)

    def _interval_scalar(self, x: float) -> int:
        i = bisect.bisect_right(self._edges_list, x) - 1
        return min(max(i, 0), len(self._heights_list) - 1)

    def height_at(self, x):
        """Terrain height (world z, m) at world x (any shape; a gap reads its bottom).

        Before x = 0 the start level holds, after the end the end level.
        """
        if np.ndim(x) == 0:
            return self._heights_list[self._interval_scalar(float(x))]
        return self.heights[self._interval(x)]

    def support_height_at(self, x):
        """Ground level (world z, m) at world x, where a gap reads its rim (the level
        around it): the surface a robot walks on, for "torso too low" checks."""
        if type(x) is float or np.ndim(x) == 0:
            return self._rims_list[self._interval_scalar(float(x))]
        return self._rims[self._interval(x)]

    def is_gap(self, x):
        """True where x (any shape) lies inside a gap."""
        x = np.asarray(x, dtype=float)
        g = self.gap_mask[self._interval(x)] & (x >= 0.0) & (x < self.length)
        return g if np.ndim(x) else bool(g)

    def boxes(self, x_before: float, x_after: float):
        """Intervals of constant height over [-x_before, length + x_after]: list of
        (x0, x1, top z, is_gap), neighbours of equal height merged (for building terrain)."""
        out = []
        xs = self.edges.copy()
        xs[0] = -x_before
        xs[-1] += x_after
        for x0, x1, h, g in zip(xs[:-1], xs[1:], self.heights, self.gap_mask):
            if out and out[-1][2] == h and out[-1][3] == bool(g):
                out[-1] = (out[-1][0], float(x1), float(h), bool(g))
            else:
                out.append((float(x0), float(x1), float(h), bool(g)))
        return out

    # ---- (de)serialisation

    def to_dict(self) -> dict:
        return {"name": self.name, "segments": [segment_to_dict(s) for s in self.segments]}

    def to_json(self) -> str:
        """JSON text (floats exact: `Course.from_json(c.to_json()) == c`)."""
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, data: dict, *, name: str = "course") -> "Course":
        if not isinstance(data, dict):
            raise CourseError(f"a course must be a table with 'segments', got {type(data).__name__}")
        unknown = sorted(set(data) - {"name", "segments"})
        if unknown:
            raise CourseError(f"unknown key(s) {unknown}; a course has 'name' and 'segments'")
        segs = data.get("segments")
        if not isinstance(segs, list) or not segs:
            raise CourseError("'segments' must be a non-empty list of tables")
        course_name = data.get("name", name)
        if not isinstance(course_name, str):
            raise CourseError(f"name = {course_name!r}: expected a string")
        return cls(course_name, tuple(segment_from_dict(s, i) for i, s in enumerate(segs)))

    @classmethod
    def from_json(cls, text: str) -> "Course":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CourseError(f"course JSON: {exc}") from None
        return cls.from_dict(data)


def load_file(path: str | Path) -> Course:
    """Read a course from a .toml or .json file; errors start with the file name."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise CourseError(f"cannot read course file {path}: {exc.strerror}") from None
    try:
        data = json.loads(raw) if path.suffix == ".json" else tomllib.loads(raw.decode())
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CourseError(f"{path}: not valid {path.suffix.lstrip('.') or 'toml'}: {exc}") from None
    try:
        return Course.from_dict(data, name=path.stem)
    except CourseError as exc:
        raise CourseError(f"{path}: {exc}") from None


def named_courses() -> list[str]:
    """Names of the courses shipped in sim_harness/courses/."""
    return sorted(p.stem for p in COURSES_DIR.glob("*.toml"))


# --------------------------------------------------------------------------- generation


@dataclass(frozen=True)
class CourseGenConfig:
    """Size ranges of generated courses, chosen for a robot about 0.75 m tall
    (Tello: leg about 0.53 m, foot 0.15 m long). Ranges are [low, high]."""

    num_obstacles_training: int = 10  # obstacles per training course (seed paper)
    num_obstacles_validation: int = 3  # obstacles per validation course (seed paper; --course random)
    spacing: tuple[float, float] = (1.0, 1.5)  # m, flat between adjacent obstacles (seed paper)
    start_flat: float = 1.5  # m, flat the robot starts on (x = 0 .. start_flat)
    end_flat: float = 1.0  # m, flat after the last obstacle; the course ends at its far end
    kinds: tuple[str, ...] = OBSTACLE_KINDS  # obstacle kinds drawn from (uniformly among the feasible ones)
    gap_width: tuple[float, float] = (0.15, 0.35)  # m, a leap for a 0.75 m robot; 0.35 is about its stride
    gap_depth: float = 1.0  # m, rim to bottom: deep enough that a foot in it is lost
    platform_height: tuple[float, float] = (0.05, 0.15)  # m, a jump up/down of up to ~30 % of leg length
    stairs_steps: tuple[int, int] = (3, 5)  # treads per flight (inclusive)
    stairs_rise: tuple[float, float] = (0.05, 0.10)  # m, per step
    stairs_run: tuple[float, float] = (0.25, 0.35)  # m, per tread: longer than the 0.15 m foot
    level_min: float = 0.0  # m, lowest ground level a course may go down to (downs are skipped below it)
    level_max: float = 0.5  # m, highest ground level a course may climb to (ups are skipped above it)
    decimals: int = 3  # sizes are rounded to this many decimals (mm), so files read like hand-made ones

    def __post_init__(self):
        unknown = sorted(set(self.kinds) - set(OBSTACLE_KINDS))
        if unknown or not self.kinds:
            raise ValueError(f"kinds: {unknown or 'empty'}: choose among {list(OBSTACLE_KINDS)}")
        for name in ("spacing", "gap_width", "platform_height", "stairs_steps", "stairs_rise", "stairs_run"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"{name} = {(lo, hi)}: need 0 < low <= high")
        if not self.level_min <= 0.0 <= self.level_max:
            raise ValueError("need level_min <= 0 <= level_max")


def generate(
    seed: int,
    num_obstacles: int | None = None,
    config: CourseGenConfig = CourseGenConfig(),
    *,
    purpose: Literal["validation", "training"] = "validation",
) -> Course:
    """A random course from `seed` (deterministic): start flat, obstacles separated
    by flats of `spacing`, end flat. `num_obstacles` defaults to the purpose's count.

    Kinds are drawn uniformly among `config.kinds` that keep the ground level in
    [level_min, level_max]; a gap is always feasible.
    """
    cfg = config
    n = num_obstacles if num_obstacles is not None else (
        cfg.num_obstacles_training if purpose == "training" else cfg.num_obstacles_validation
    )
    rng = np.random.default_rng(seed)

    def draw(lo_hi):
        return round(float(rng.uniform(*lo_hi)), cfg.decimals)

    segs: list[Segment] = [Flat(cfg.start_flat)]
    level = 0.0
    eps = 1e-9
    for k in range(n):
        if k > 0:
            segs.append(Flat(draw(cfg.spacing)))
        steps = int(rng.integers(cfg.stairs_steps[0], cfg.stairs_steps[1] + 1))
        sizes = {
            "gap": Gap(draw(cfg.gap_width), cfg.gap_depth),
            "platform_up": PlatformUp(draw(cfg.platform_height)),
            "platform_down": PlatformDown(draw(cfg.platform_height)),
            "stairs_up": StairsUp(steps, draw(cfg.stairs_rise), draw(cfg.stairs_run)),
            "stairs_down": StairsDown(steps, draw(cfg.stairs_rise), draw(cfg.stairs_run)),
        }

        def after(seg):
            if isinstance(seg, PlatformUp):
                return level + seg.height
            if isinstance(seg, PlatformDown):
                return level - seg.height
            if isinstance(seg, StairsUp):
                return level + seg.num_steps * seg.rise
            if isinstance(seg, StairsDown):
                return level - seg.num_steps * seg.rise
            return level

        feasible = [
            kind for kind in cfg.kinds
            if cfg.level_min - eps <= after(sizes[kind]) <= cfg.level_max + eps
        ]
        if not feasible:
            feasible = ["gap"]
        seg = sizes[feasible[int(rng.integers(len(feasible)))]]
        level = after(seg)
        segs.append(seg)
    segs.append(Flat(cfg.end_flat))
    return Course(f"random_{purpose}_seed{seed}", tuple(segs))


def resolve(spec: str, seed: int = 0, config: CourseGenConfig = CourseGenConfig()) -> Course:
    """The course a `--course` flag names: "random" (a validation course drawn
    from `seed`), a shipped name (`flat`, `gap_0.3`, ...), or a .toml/.json file path."""
    if spec == "random":
        return generate(seed, config=config)
    path = Path(spec)
    if path.suffix in (".toml", ".json") and path.exists():
        return load_file(path)
    named = COURSES_DIR / f"{spec}.toml"
    if named.exists():
        return load_file(named)
    raise CourseError(
        f"--course {spec!r}: not 'random', not a shipped course ({', '.join(named_courses())}) "
        "and not an existing .toml/.json file"
    )


__all__ = [
    "COURSES_DIR", "CourseError", "Flat", "Gap", "PlatformUp", "PlatformDown", "StairsUp",
    "StairsDown", "Segment", "SEGMENT_TYPES", "OBSTACLE_KINDS", "Obstacle", "GapSpan", "Course",
    "CourseGenConfig", "generate", "load_file", "named_courses", "resolve",
    "segment_to_dict", "segment_from_dict",
]

