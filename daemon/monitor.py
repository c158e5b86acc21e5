"""The daemon's monitoring channels: BG_ESTIMATE, BG_WBC, BG_MPC_PLAN and BG_POLICY.

    monitor = MonitorPublisher(lc, rate_hz=100.0)
    monitor.after_tick(t, utime, controller)     # once per controller tick (app.py)

What a controller exposes is read duck-typed, so a controller without an estimator (hold)
publishes nothing and a new controller gets monitoring by naming the same attributes:

- `last_estimate` (estimator.EstimatorOutput) -> BG_ESTIMATE, at `rate_hz`;
- `last_wbic` (wbic.WbicOutput) -> BG_WBC, at `rate_hz`;
- `plan` (mpc.MpcPlan) -> BG_MPC_PLAN, once per new plan (each MPC solve);
- `take_planner_queries()` -> a list of PlannerQuery -> BG_POLICY, one per query.

The rate is counted in the time the controller is given (simulated time in lockstep), so a
lockstep log holds the same messages whatever the machine's speed. Nothing here changes the
command: it runs after the controller's step, and an encoding error is counted and reported
once, never raised into the tick (monitoring must not stop the robot).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
import numpy.ma  # noqa: F401  (np.median imports it on its first call: 40 ms inside a tick)

from bgloco.messages import bglcm
from bgloco.messages import channels as ch

from .gait import BgAction

_MPC_STATUS = {"solved": bglcm.mpc_plan_t.STATUS_SOLVED, "max_iter": bglcm.mpc_plan_t.STATUS_MAX_ITER}


@dataclass(frozen=True)
class PlannerQuery:
    """One planner query, for BG_POLICY: at time t (s, the action's start), `planner` (its name)
    gave `action`; observation: the policy's input ((26,) float32) where the planner has one,
    else None; inference_time: the query's wall time, s."""

    t: float
    planner: str
    observation: np.ndarray | None
    action: BgAction
    inference_time: float


class MonitorPublisher:
    """Publishes a controller's monitoring messages (module docstring)."""

    def __init__(self, lc, rate_hz: float = 100.0):
        if not rate_hz > 0.0:
            raise ValueError(f"monitor: rate_hz must be > 0, got {rate_hz!r} (100 Hz is the default)")
        self.lc = lc
        self.period = 1.0 / float(rate_hz)
        self._next = -np.inf
        self._plan = None
        self.seq = {ch.ESTIMATE: 0, ch.WBC: 0, ch.MPC_PLAN: 0, ch.POLICY: 0}
        self.errors = 0
        self._est = bglcm.estimate_t()
        self._wbc = bglcm.wbc_t()

    @property
    def published(self) -> dict[str, int]:
        """Messages published per channel."""
        return dict(self.seq)

    def after_tick(self, t: float, utime: int, controller) -> None:
        """Publish what is due after one controller tick at time t (s; utime the same in us)."""
        try:
            if t >= self._next - 1e-9:
                self._next = t + self.period if self._next == -np.inf else max(self._next + self.period, t)
                est = getattr(controller, "last_estimate", None)
                if est is not None:
                    self._publish(ch.ESTIMATE, self._encode_estimate(est, utime))
                out = getattr(controller, "last_wbic", None)
                if out is not None:
                    self._publish(ch.WBC, self._encode_wbc(out, utime))
            plan = getattr(controller, "plan", None)
            if plan is not None and plan is not self._plan:
                self._plan = plan
                self._publish(ch.MPC_PLAN, encode_plan(plan, self.seq[ch.MPC_PLAN]))
            take = getattr(controller, "take_planner_queries", None)
            if take is not None:
                for query in take():
                    self._publish(ch.POLICY, encode_query(query, self.seq[ch.POLICY]))
        except Exception as exc:  # monitoring must never stop the control loop
            self.errors += 1
            if self.errors == 1:
                print(f"bgloco daemon: monitoring message not published ({type(exc).__name__}: {exc}); "
                      f"further errors are only counted", file=sys.stderr)

    def _publish(self, channel: str, data: bytes) -> None:
        self.lc.publish(channel, data)
        self.seq[channel] += 1

    def _encode_estimate(self, est, utime: int) -> bytes:
        m = self._est
        m.utime, m.seq = int(utime), self.seq[ch.ESTIMATE]
        m.p_WB = est.p_WB.tolist()
        m.quat_WB = est.quat_WB.tolist()
        m.v_WB = est.v_WB.tolist()
        m.w_B = est.w_B.tolist()
        m.p_WCoM = est.p_WCoM.tolist()
        m.v_WCoM = est.v_WCoM.tolist()
        m.contact = [bool(c) for c in est.contact]
        m.cov_diag = est.cov_diag.tolist()
        return m.encode()

    def _encode_wbc(self, out, utime: int) -> bytes:
        m = self._wbc
        m.utime, m.seq = int(utime), self.seq[ch.WBC]
        m.num_tasks = len(out.task_names)
        m.task_names = list(out.task_names)
        m.task_errors = np.asarray(out.task_errors, float).tolist()
        m.num_joints = int(out.tau.size)
        m.tau = out.tau.tolist()
        m.num_contacts = int(out.f_W.shape[0])
        m.f_W = out.f_W.tolist()
        m.qp_time = float(out.qp_time)
        m.qp_status = int(out.qp_status)
        return m.encode()


def encode_plan(plan, seq: int) -> bytes:
    """mpc_plan_t bytes of an mpc.MpcPlan: the N + 1 knot states, the N intervals' forces and
    contacts (the last knot's zero / false)."""
    m = bglcm.mpc_plan_t()
    n1 = int(plan.t_knots.size)
    nc = int(plan.f_W.shape[1])
    m.utime, m.seq = int(round(plan.t0 * 1e6)), int(seq)
    m.dt = float(np.median(plan.dt)) if plan.dt.size else 0.0
    m.num_knots, m.num_contacts = n1, nc
    m.t_knot = (plan.t_knots - plan.t_knots[0]).tolist()
    m.p_WCoM = plan.p_WC.tolist()
    m.rpy_WB = plan.rpy.tolist()
    m.v_WCoM = plan.v_WC.tolist()
    m.w_B = plan.w_B.tolist()
    f = np.zeros((n1, nc, 3))
    f[:-1] = plan.f_W
    c = np.zeros((n1, nc), bool)
    c[:-1] = plan.contact
    m.f_W = f.tolist()
    m.contact = c.tolist()
    m.solve_time = float(plan.solve_time_s)
    m.status = _MPC_STATUS.get(plan.status, bglcm.mpc_plan_t.STATUS_INFEASIBLE)
    return m.encode()


def encode_query(q, seq: int) -> bytes:
    """policy_t bytes of a PlannerQuery."""
    m = bglcm.policy_t()
    m.utime, m.seq = int(round(q.t * 1e6)), int(seq)
    m.planner = q.planner
    obs = np.asarray(q.observation if q.observation is not None else (), np.float32).ravel()
    m.num_obs = int(obs.size)
    m.obs = obs.tolist()
    a = q.action
    m.v_des = float(a.v_des)
    m.step_x_left, m.step_x_right = float(a.step_x_left), float(a.step_x_right)
    m.gait = int(a.gait)                   # gait.Gait codes are policy_t's GAIT_*
    m.inference_time = float(q.inference_time)
    return m.encode()
