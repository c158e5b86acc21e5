"""`bgloco bench mpc`: MPC solve time over a simulated walking sequence.

The loop: a single rigid body (the true nonlinear SRB, RK4 at 1 ms) is driven by
the MPC's planned forces applied exactly (ideal force tracking: no legs, no
WBIC); a scripted planner queues walking actions whenever the contact
sequence no longer covers the horizon (the paper's rule), with x footholds
under the CoM's predicted mid-stance position and y from the paper's
velocity-reversal rule. The MPC is re-solved every `mpc_period` s (default
0.03 s, so t0 is off the 0.05 s gait grid most of the time).

Timing is wall clock around `ConvexMpc.solve` only (QP build + proxsuite +
rollout of the plan). BLAS runs single-threaded (as the MPC worker must:
multithreaded OpenBLAS on small matrices is 10-50x slower on 2 shared cores).
"""

from __future__ import annotations

import gc
import json
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from bgloco.daemon.realtime import freeze_heap, limit_blas_threads
from bgloco.tools.benchmarks import write_json

from bgloco.daemon import mpc as M
from bgloco.daemon.footholds import FootholdParams, plan_footholds
from bgloco.daemon.gait import BgAction, Gait
from bgloco.daemon.schedule import ContactSchedule, FootGeometry, Foothold


# --------------------------------------------------------------------------
def srb_derivative(x: np.ndarray, f_W: np.ndarray, p_W: np.ndarray, mass: float, I_B: np.ndarray,
                   I_B_inv: np.ndarray) -> np.ndarray:
    """Continuous SRB: x = [p (3), R (9 row-major), v (3), w_B (3)] -> dx/dt.

    m a = sum f + m g;  I dw/dt + w x I w = R^T sum (p_i - p) x f_i;  dR/dt = R [w]x.
    """
    p, R, v, w = x[0:3], x[3:12].reshape(3, 3), x[12:15], x[15:18]
    a = f_W.sum(axis=0) / mass + np.array([0.0, 0.0, -M.GRAVITY])
    tau_B = R.T @ np.cross(p_W - p, f_W).sum(axis=0)
    wdot = I_B_inv @ (tau_B - np.cross(w, I_B @ w))
    return np.concatenate([v, (R @ M.hat(w)).ravel(), a, wdot])


def rk4_step(x, f_W, p_W, dt, mass, I_B, I_B_inv):
    """One RK4 step of `srb_derivative` with constant forces; R re-orthonormalised."""
    k1 = srb_derivative(x, f_W, p_W, mass, I_B, I_B_inv)
    k2 = srb_derivative(x + 0.5 * dt * k1, f_W, p_W, mass, I_B, I_B_inv)
    k3 = srb_derivative(x + 0.5 * dt * k2, f_W, p_W, mass, I_B, I_B_inv)
    k4 = srb_derivative(x + dt * k3, f_W, p_W, mass, I_B, I_B_inv)
    y = x + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    U, _, Vt = np.linalg.svd(y[3:12].reshape(3, 3))
    y[3:12] = (U @ Vt).ravel()
    return y


def state_to_x(s: M.SrbState) -> np.ndarray:
    return np.concatenate([s.p_WC, s.R_WB.ravel(), s.v_WC, s.w_B])


def x_to_state(x: np.ndarray) -> M.SrbState:
    return M.SrbState(x[0:3], x[3:12].reshape(3, 3), x[12:15], x[15:18])


@dataclass(frozen=True)
class WalkScenario:
    """Closed-loop walking used by the benchmark and the tests."""

    v_des: float = 0.5            # forward speed, m/s
    yaw_rate: float = 0.0         # operator yaw rate, rad/s
    com_height: float = 0.6       # nominal CoM height over the terrain, m
    duration: float = 3.0         # simulated time, s
    mpc_period: float = 0.03      # MPC re-solve period, s
    sim_dt: float = 0.001         # plant step, s
    gait: Gait = Gait.WALK
    half_width: float = 0.1       # nominal lateral foot offset, m


def walk(mass: float, inertia_B: np.ndarray, scenario: WalkScenario = WalkScenario(), mu: float = 0.6,
         f_max: float | None = None, settings: M.MpcSettings = M.MpcSettings(),
         geometry: FootGeometry = FootGeometry()) -> dict:
    """Run the closed loop; returns solve times (s), plan statuses and the final state."""
    sc = scenario
    f_max = 2.0 * mass * M.GRAVITY if f_max is None else f_max
    ctrl = M.ConvexMpc(mass, inertia_B, mu, 0.0, f_max, settings)
    I_B = np.asarray(inertia_B, float)
    I_inv = np.linalg.inv(I_B)
    fp = FootholdParams(h_com=sc.com_height, y0_left=sc.half_width, y0_right=-sc.half_width)
    flat = lambda x, y: 0.0  # noqa: E731
    t = 0.0
    sched = ContactSchedule(Foothold([0.0, sc.half_width, 0.0], 0.0), Foothold([0.0, -sc.half_width, 0.0], 0.0),
                            0.2, geometry)
    x = state_to_x(M.SrbState([0.0, 0.0, sc.com_height], np.eye(3), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]))
    plan = None
    times, cpu_times, statuses, lin_err, iters = [], [], [], [], []
    n_steps = int(round(sc.duration / sc.sim_dt))
    fell_at = None
    next_solve = 0.0
    for i in range(n_steps):
        t = i * sc.sim_dt
        if t >= next_solve - 1e-12:
            state = x_to_state(x)
            while not sched.covers(t, ctrl.settings.horizon):
                t_a = sched.t_end
                if plan is not None and plan.t_knots[0] <= t_a <= plan.t_knots[-1]:
                    ps = plan.sample(t_a)
                    p_c, v_c, yaw = ps.p_WC, ps.v_WC, M.yaw_of(ps.R_WB)
                else:
                    p_c, v_c, yaw = state.p_WC, state.v_WC, M.yaw_of(state.R_WB)
                right = sched.last_footholds()[1]
                v = sc.v_des
                # x under the CoM's predicted mid-stance positions (left 0.45 s, right 0.75 s)
                c, s_ = math.cos(yaw), math.sin(yaw)
                x_c = (p_c[0] - right.p_W[0]) * c + (p_c[1] - right.p_W[1]) * s_
                v_x = v_c[0] * c + v_c[1] * s_
                lead = 0.5 * (v_x - v)  # step further when faster than desired
                action = BgAction(v, x_c + 0.45 * v + 0.3 * lead, x_c + 0.75 * v + 0.3 * lead, sc.gait)
                fps = plan_footholds(action, right, yaw, p_c, v_c, flat, fp)
                sched.append(action, fps.left, fps.right)
            sched.drop_before(t - 1.0)
            tk = ctrl.knot_times(t)
            window = sched.window(tk)
            ref = M.make_reference(tk, state, window.v_des, sc.yaw_rate, sc.com_height, window.support_z)
            cpu0 = time.thread_time()
            try:
                plan = ctrl.solve(t, state, window, ref)
            except ValueError:  # the body fell (outside the model's range)
                fell_at = t
                break
            cpu_times.append(time.thread_time() - cpu0)
            times.append(plan.solve_time_s)
            statuses.append(plan.status)
            lin_err.append(plan.linearization_error)
            iters.append(plan.iterations)
            next_solve += sc.mpc_period
        smp = plan.sample(t + 0.5 * sc.sim_dt)
        x = rk4_step(x, smp.f_W, sched.contact_points_W(t + 0.5 * sc.sim_dt), sc.sim_dt, mass, I_B, I_inv)
    final = x_to_state(x)
    return {"solve_times_s": np.array(times), "solve_cpu_times_s": np.array(cpu_times), "statuses": statuses,
            "linearization_error": np.array(lin_err), "iterations": np.array(iters), "final_state": final,
            "t_end": t, "fell_at_s": fell_at}


def bench_mpc(robot_mass: float, inertia_B: np.ndarray, n_solves: int = 300, mu: float = 0.6,
              scenario: WalkScenario | None = None, single_thread_blas: bool = True,
              settings: M.MpcSettings = M.MpcSettings()) -> dict:
    """Time MPC solves over closed-loop walking; returns a JSON-able dict (ms figures)."""
    if single_thread_blas:
        limit_blas_threads(1)
    sc = scenario or WalkScenario()
    sc = WalkScenario(**{**sc.__dict__, "duration": n_solves * sc.mpc_period})
    # what the MPC worker does before its loop (mpc_worker._worker_main): the heap so far frozen out
    # of the cyclic collector, else each full collection of the `bgloco` command's heap (all its
    # modules) lands in one solve: max 14-20 ms against 3.7-3.8 ms frozen, the same code
    freeze_heap()
    try:
        out = walk(robot_mass, inertia_B, sc, mu=mu, settings=settings)
    finally:
        gc.unfreeze()
    ts = out["solve_times_s"][1:] * 1e3  # the first solve is the cold start (3 passes)
    cpu = out["solve_cpu_times_s"][1:] * 1e3
    fin = out["final_state"]
    return {
        "n_solves": int(ts.size),
        "median_ms": float(np.median(ts)),
        "p99_ms": float(np.percentile(ts, 99)),
        "max_ms": float(ts.max()),
        "cpu_median_ms": float(np.median(cpu)),   # thread CPU time: what an unshared core would see
        "cpu_p99_ms": float(np.percentile(cpu, 99)),
        "cpu_max_ms": float(cpu.max()),
        "cold_start_ms": float(out["solve_times_s"][0] * 1e3),
        "gait": sc.gait.name.lower(),
        "mean_iterations": float(out["iterations"].mean()),
        "solved_fraction": float(np.mean([s == "solved" for s in out["statuses"]])),
        "max_linearization_error": float(out["linearization_error"][1:].max()),
        "final_com_height_m": float(fin.p_WC[2]),
        "final_x_m": float(fin.p_WC[0]),
        "final_tilt_rad": float(math.acos(max(-1.0, min(1.0, fin.R_WB[2, 2])))),
        "fell_at_s": out["fell_at_s"],
        "mass_kg": float(robot_mass),
        "inertia_diag": [float(v) for v in np.diag(inertia_B)],
    }


def _robot_srbd(name: str):
    """(mass kg, inertia (3,3) about the CoM in the torso frame kg m^2, CoM height m) of a robot."""
    from bgloco import robots

    srbd = robots.load(name).srbd
    return float(srbd.mass), np.asarray(srbd.I_C_B, float), float(srbd.com_height)


def register(subparsers) -> None:
    """Adds `mpc` to `bgloco bench`'s sub-commands."""
    p = subparsers.add_parser("mpc", help="time MPC solves over a simulated walking sequence",
                              description="MPC solve time (median / p99 / max, wall and CPU) over a "
                                          "closed-loop walking run of the robot's single rigid body.")
    p.add_argument("--robot", default="tello", help="robot name (default tello)")
    p.add_argument("--solves", type=int, default=300, help="number of timed solves (default 300)")
    p.add_argument("--gait", choices=[g.name.lower() for g in Gait], default="walk")
    p.add_argument("--speed", type=float, default=0.5, help="commanded speed, m/s (default 0.5)")
    p.add_argument("--kin-x-half", type=float, default=None, metavar="M",
                   help="also time the MPC with its kinematic box (MpcSettings.kin_x_half = M, as under the "
                        "BG-policy) in the same process, and report both and their ratio")
    p.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write the figures here")
    p.set_defaults(func=run)


def run(args) -> int:
    from bgloco.robots import RobotModelError

    try:
        mass, inertia, h = _robot_srbd(args.robot)
    except RobotModelError as exc:
        print(f"bgloco bench mpc: {exc}", file=sys.stderr)
        return 2
    if args.solves < 10:
        print(f"bgloco bench mpc: --solves {args.solves} is too few for a p99 (use >= 10)", file=sys.stderr)
        return 2
    if args.kin_x_half is not None and not 0.0 < args.kin_x_half <= 1.0:
        print(f"bgloco bench mpc: --kin-x-half {args.kin_x_half} must be in (0, 1] m", file=sys.stderr)
        return 2
    scenario = WalkScenario(v_des=args.speed, gait=Gait[args.gait.upper()], com_height=h)
    result = bench_mpc(mass, inertia, args.solves, scenario=scenario)
    if args.kin_x_half is not None:
        boxed = bench_mpc(mass, inertia, args.solves, scenario=scenario,
                          settings=M.MpcSettings(kin_x_half=args.kin_x_half))
        result = {**result, "kin_box": {"kin_x_half": args.kin_x_half, **boxed},
                  "kin_box_ratio": {k: boxed[k] / result[k] for k in ("median_ms", "p99_ms", "cpu_median_ms",
                                                                       "cpu_p99_ms")}}
    result["robot"] = args.robot
    result["com_height_m"] = h
    result = write_json(args.json_out, result)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser()
    register(ap.add_subparsers(dest="cmd", required=True))
    a = ap.parse_args(sys.argv[1:] or ["mpc"])
    raise SystemExit(a.func(a))
