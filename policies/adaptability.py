"""The seed paper's adaptability experiment ("Demonstrating the BG-Policy's Adaptability"), redone
in the 2D world the policy was trained in.

The robot starts from the same state (`Env2d.reset` with one seed: the same feet, CoM state and
observation-noise draws) on courses that differ only in the distance from the start to a gap.
Each policy step is recorded: the action (v_des, the two footholds, the gait), where the feet
land, the trajectory optimisation's CoM path over the step and its CoM speed at the end. The
paper's figure: with the gap moved closer, the policy slows down, shortens its steps, then leaps;
with the gap further away it keeps its regular steps, and leaps. `plot` draws both runs over the
terrain profile, one row each, with the speeds below.

Deterministic: the policy acts without sampling and the env's noise is seeded.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from bgloco.daemon.gait import GAIT_DURATION, Gait
from bgloco.policies.action import decode_action
from bgloco.policies.env2d import Env2d, Env2dConfig
from bgloco.sim_harness.courses import Course, Flat, Gap

START_SEED = 0
"""Env2d.reset seed shared by every run: the same start state."""


def gap_course(distance: float, width: float = 0.3, after: float = 3.0) -> Course:
    """Flat ground with one gap whose near edge is `distance` m from the start (x = 0)."""
    if not distance > 0.0:
        raise ValueError(f"distance = {distance!r}: the gap's near edge must be > 0 m from the start")
    return Course(name=f"gap {width:g} m at {distance:g} m", segments=(Flat(distance), Gap(width), Flat(after)))


@dataclass
class _Recorder:
    """A TO solver that keeps its last solution (Env2d.step keeps only the final state)."""

    solver: object
    last: object = None

    def solve(self, problem):
        self.last = self.solver.solve(problem)
        return self.last


def run(policy: Callable[[np.ndarray], np.ndarray], distance: float, width: float = 0.3,
        max_steps: int = 20, seed: int = START_SEED) -> dict:
    """One episode on `gap_course(distance, width)`; returns the per-step record (JSON-ready).

    steps[i]: gait, v_des (m/s), step_x_left / step_x_right (m, from the right foot), the new
    left / right foothold x (m, world; for a last step off solid ground, where the action put
    them), the TO's CoM x / z over the step (knots) and CoM speed at its end (m/s) when it was
    solved; and how the episode ended."""
    course = gap_course(distance, width)
    env = Env2d(Env2dConfig(), course=course)
    rec = _Recorder(env.solver)
    env.solver = rec
    obs, _ = env.reset(seed=seed, options={"course": course})
    start = {"com_x": float(env.x[0]), "com_z": float(env.x[1]), "v_x": float(env.x[3]),
             "left_x": float(env.feet_W[0, 0]), "right_x": float(env.feet_W[1, 0])}
    steps, end = [], "steps used up"
    for i in range(max_steps):
        a = np.asarray(policy(obs), dtype=np.float32)
        act = decode_action(a)
        x_r = float(env.feet_W[1, 0])          # the footholds are measured from the right (stance) foot
        rec.last = None
        obs, _, term, trunc, info = env.step(a)
        sol = rec.last
        # where the action puts the feet (the env moves them there unless a foot is off solid ground)
        step = {"i": i, "t": i * GAIT_DURATION, "gait": Gait(act.gait).name.lower(), "v_des": act.v_des,
                "step_x_left": act.step_x_left, "step_x_right": act.step_x_right,
                "left_x": x_r + act.step_x_left, "right_x": x_r + act.step_x_right}
        if sol is not None and not info["violate"]:
            step.update(com_x=sol.X[:, 0].tolist(), com_z=sol.X[:, 1].tolist(), v_end=float(sol.X[-1, 3]))
        steps.append(step)
        if info["violate"]:
            end = "a foot off solid ground"
            break
        if info["to_failed"]:
            end = "the trajectory optimisation failed"
            break
        if info["success"]:
            end = "crossed"
            break
        if term or trunc:
            break
    return {"distance": distance, "width": width, "course": course.name, "start": start,
            "steps": steps, "end": end, "crossed": end == "crossed"}


def summary(r: dict) -> str:
    """One line per step: gait, v_des, step lengths and the speed reached."""
    lines = [f"{r['course']}: {r['end']} after {len(r['steps'])} steps"]
    prev_r = r["start"]["right_x"]
    for s in r["steps"]:
        lines.append(f"  {s['i']:2d} {s['gait']:4s} v_des {s['v_des']:.2f} m/s  left {s['left_x']:.2f} m  "
                     f"right {s['right_x']:.2f} m (stride {s['right_x'] - prev_r:.2f} m)"
                     + (f"  v_x at its end {s['v_end']:.2f} m/s" if "v_end" in s else ""))
        prev_r = s["right_x"]
    return "\n".join(lines)


_GAIT_COLORS = {"walk": "tab:green", "leap": "tab:red", "jump": "tab:purple"}


def plot(runs: list[dict], out: str | Path, title: str = "") -> Path:
    """The figure: per run the terrain profile, the CoM path and the footholds (coloured by the
    gait of the action that placed them), then v_des and the CoM speed per step for all runs."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(runs)
    fig, axes = plt.subplots(n + 1, 1, figsize=(11, 2.6 * n + 2.6), sharex=True,
                             gridspec_kw={"height_ratios": [2] * n + [1.4]})
    x_hi = max(max([s["right_x"] for s in r["steps"]] + [r["distance"] + r["width"]]) for r in runs) + 0.4
    for ax, r in zip(axes, runs):
        a, b = r["distance"], r["distance"] + r["width"]
        ax.fill_between([-0.2, a], -0.1, 0.0, color="0.85", lw=0)
        ax.fill_between([b, x_hi], -0.1, 0.0, color="0.85", lw=0)
        ax.fill_between([a, b], -0.1, 0.0, color="tab:red", alpha=0.25, lw=0)
        ax.plot([-0.2, a, a, b, b, x_hi], [0.0, 0.0, -0.1, -0.1, 0.0, 0.0], color="0.4", lw=1)
        for s in r["steps"]:
            if "com_x" in s:
                ax.plot(s["com_x"], s["com_z"], color="k", lw=1.2)
            col = _GAIT_COLORS[s["gait"]]
            ax.plot(s["left_x"], 0.0, "v", color=col, ms=8, mec="tab:blue", mew=1.5)
            ax.plot(s["right_x"], 0.0, "^", color=col, ms=8, mec="tab:orange", mew=1.5)
            ax.annotate(str(s["i"]), (s["right_x"], 0.02), fontsize=7, ha="center")
        ax.plot(r["start"]["left_x"], 0.0, "v", color="w", mec="tab:blue", ms=8)
        ax.plot(r["start"]["right_x"], 0.0, "^", color="w", mec="tab:orange", ms=8)
        ax.set_ylim(-0.1, 0.85)
        ax.set_ylabel("z [m]")
        ax.set_title(f"{r['course']}: {r['end']} in {len(r['steps'])} steps", fontsize=9)
    handles = [plt.Line2D([], [], ls="", marker="s", color=c, label=g) for g, c in _GAIT_COLORS.items()]
    handles += [plt.Line2D([], [], ls="", marker="v", color="w", mec="tab:blue", label="left foothold"),
                plt.Line2D([], [], ls="", marker="^", color="w", mec="tab:orange", label="right foothold"),
                plt.Line2D([], [], color="k", label="CoM (TO)")]
    axes[0].legend(handles=handles, fontsize=7, ncol=6, loc="upper left")
    ax = axes[-1]
    for r, style in zip(runs, itertools.cycle(("-", "--", ":", "-."))):
        xs = [s["com_x"][0] for s in r["steps"] if "com_x" in s]
        ax.step(xs, [s["v_des"] for s in r["steps"] if "com_x" in s], style, where="post", color="tab:green",
                label=f"v_des, gap at {r['distance']:g} m")
        ax.plot([s["com_x"][-1] for s in r["steps"] if "com_x" in s],
                [s["v_end"] for s in r["steps"] if "com_x" in s], style, marker=".", color="k",
                label=f"CoM v_x at each step's end, gap at {r['distance']:g} m")
    ax.set_ylabel("speed [m/s]")
    ax.set_xlabel("x [m]")
    ax.legend(fontsize=7, ncol=2)
    fig.suptitle(title or "BG-policy adaptability: the same start state, the gap at two distances (2D world)",
                 fontsize=10)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
