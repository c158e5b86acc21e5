"""The course judge: success, failure with its reason, distance travelled.

It is the simulator, so it uses the true state (MuJoCo data), never the
emulated sensors. Rules (DESIGN.md "Terrain and courses"):

- success: the whole-body CoM x passes the course end (`Course.length`);
- failure, first one found wins, with a reason string:
  - "torso too low": torso origin below `torso_min_fraction` of the robot's
    nominal base height above the walking surface under it (a gap counts as
    its rim level, so a body falling into a gap is caught here too);
  - "body touched terrain: <body>": any robot body other than the two feet
    (including a carried box) in contact with the terrain;
  - "foot in gap": a foot contact site (toe or heel) inside a gap's x-extent
    and more than `gap_margin` below the gap's rim;
  - "timeout": the run's duration ended before the end was reached (set by
    `timeout()`, called by the harness).
- distance: CoM x now minus CoM x at the start, m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bgloco.sim_harness.courses import Course

RUNNING, SUCCESS, FAILURE = 0, 1, 2  # = sim_truth_t.JUDGE_*


@dataclass(frozen=True)
class JudgeConfig:
    """Failure thresholds."""

    torso_min_fraction: float = 0.5  # torso lower than this x nominal base height above the surface: a fall
    gap_margin: float = 0.03  # m, a foot site this far below a gap's rim inside the gap: a foot in the gap
    contact_distance: float = 0.0  # m, contacts with distance <= this count as touching


@dataclass(frozen=True)
class Verdict:
    """The judge's state after an update."""

    status: int  # RUNNING, SUCCESS or FAILURE
    reason: str  # failure reason ("" while running / on success)
    distance: float  # m, CoM x travelled since the start
    t: float  # s, sim time of the verdict (of the last update while running)


class Judge:
    """Evaluates one run; `update` is cheap (a loop over the few contacts, vectorised over the 4 foot sites)."""

    def __init__(self, course: Course, scene, base_height_nominal: float, config: JudgeConfig = JudgeConfig()):
        self.course = course
        self.scene = scene
        self.config = config
        self.min_torso = config.torso_min_fraction * base_height_nominal
        m = scene.model
        self._body_names = [m.body(b).name for b in range(m.nbody)]
        # geom class: 0 terrain, 1 left foot, 2 right foot, 3 any other body (a fall)
        self._cls = np.where(scene.terrain_geom, 0, np.where(scene.foot_geom > 0, scene.foot_geom, 3))
        # terrain has contype 0 and robot geoms conaffinity 0, so every contact pairs one terrain
        # geom with one non-terrain geom; terrain geoms come first (world body), so the larger
        # id of a pair is the robot's
        ter, non = np.flatnonzero(scene.terrain_geom), np.flatnonzero(~scene.terrain_geom)
        self._terrain_first = len(non) == 0 or len(ter) == 0 or ter.max() < non.min()
        self._cls_list = self._cls.tolist()  # (the per-contact loop reads Python lists)
        self._terrain_list = np.asarray(scene.terrain_geom, dtype=bool).tolist()
        self._gaps = [(g.x_start, g.x_end, g.rim - config.gap_margin) for g in course.gaps]
        self.reset(None)

    def reset(self, data) -> None:
        """Start a run from `data` (the start state); None: distance origin at the start x."""
        self._x0 = float(data.sensordata[self.scene.com_adr]) if data is not None else 0.0
        self.verdict = Verdict(RUNNING, "", 0.0, 0.0)
        self.last_contacts = self.contacts(data) if data is not None else (False, False, -1)

    def contacts(self, data) -> tuple[bool, bool, int]:
        """(left foot touches terrain, right foot touches, first other robot body touching or -1)."""
        n = data.ncon
        if n == 0:
            return False, False, -1
        con = data.contact
        # a plain loop over the few contacts (a handful while standing or walking) costs less
        # than the numpy calls; the first other body in contact order is reported, as before
        cls, ter, limit = self._cls_list, self._terrain_list, self.config.contact_distance
        left = right = False
        other_geom = -1
        for (g1, g2), dist in zip(con.geom[:n].tolist(), con.dist[:n].tolist()):
            if dist > limit:
                continue
            if self._terrain_first:
                g = g1 if g1 > g2 else g2
            else:
                g = g2 if ter[g1] else g1
            k = cls[g]
            if k == 1:
                left = True
            elif k == 2:
                right = True
            elif k == 3 and other_geom < 0:
                other_geom = g
        body = int(self.scene.model.geom_bodyid[other_geom]) if other_geom >= 0 else -1
        return left, right, body

    def update(self, t: float, data) -> Verdict:
        """Judge the state in `data` at sim time t; a decided verdict stays."""
        if self.verdict.status != RUNNING:
            self.last_contacts = self.contacts(data)
            return self.verdict
        s, c = self.scene, self.course
        com_x = float(data.sensordata[s.com_adr])
        distance = com_x - self._x0
        reason = ""
        x_torso, _, z_torso = data.xpos[s.torso_body].tolist()
        if z_torso - c.support_height_at(x_torso) < self.min_torso:
            reason = "torso too low"
        self.last_contacts = self.contacts(data)
        if not reason:
            body = self.last_contacts[2]
            if body >= 0:
                reason = f"body touched terrain: {self._body_names[body]}"
        if not reason and self._gaps:
            for x, _, z in data.site_xpos[s.foot_sites].tolist():
                if any(x0 <= x < x1 and z < z_min for x0, x1, z_min in self._gaps):
                    reason = "foot in gap"
                    break
        if reason:
            self.verdict = Verdict(FAILURE, reason, distance, t)
        elif com_x >= c.length:
            self.verdict = Verdict(SUCCESS, "", distance, t)
        else:
            self.verdict = Verdict(RUNNING, "", distance, t)
        return self.verdict

    def timeout(self, t: float, *, survived_is_success: bool = False) -> Verdict:
        """The run's time is up, undecided: a failure "timeout" (goal: cross the course), or
        with `survived_is_success` (goal: survive, e.g. standing and pushes) a success."""
        if self.verdict.status == RUNNING:
            if survived_is_success:
                self.verdict = Verdict(SUCCESS, "", self.verdict.distance, t)
            else:
                self.verdict = Verdict(FAILURE, "timeout", self.verdict.distance, t)
        return self.verdict

    def fail(self, t: float, reason: str) -> Verdict:
        """An external failure (e.g. "daemon lost") unless already decided."""
        if self.verdict.status == RUNNING:
            self.verdict = Verdict(FAILURE, reason, self.verdict.distance, t)
        return self.verdict


__all__ = ["JudgeConfig", "Judge", "Verdict", "RUNNING", "SUCCESS", "FAILURE"]
