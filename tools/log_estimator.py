"""`bgloco log estimator`: replay the state estimator on a log, with other settings, offline.

    bgloco log estimator run.lcmlog [--config EST.toml ...] [--json OUT]

The estimator's inputs are all on the control channels of a log: the joint states
(BG_JOINT_STATE), the IMU (BG_IMU) and, on BG_ESTIMATE, the contact flags the filter used at
each tick. So a run can be re-estimated with another EstimatorConfig without running it
again: each tick (one per BG_JOINT_STATE) steps a fresh StateEstimator with that state, the
newest IMU message before it and the tick's contact flags, starting from the same reset as
the controllers (the first tick's inputs, every point in contact). The replay is open loop:
the controller's commands, and so the robot's motion, are the logged ones.

The contact flags are exact on ticks that have their BG_ESTIMATE (matched by utime): in
lockstep, every tick when the daemon's `monitor_hz` equals its tick rate (a DaemonConfig
file with `monitor_hz = 500.0`, e.g. `bgloco sim --daemon-args "--config FILE"`). With
the default 100 Hz the flags between two estimates are held from the earlier one (a
contact change is seen up to 10 ms late); the report says how many ticks had their own.

Figures per config (`baseline` is the controller's own estimator settings: the robot's
walk.toml [estimator] for the walk controller, the defaults otherwise; each `--config` is a
TOML file of EstimatorConfig keys over the baseline's):

- against BG_SIM_TRUTH (sim logs: the free joint's position and world velocity, matched by
  utime): velocity error RMS (all axes, and z), base height error at the first and the last
  truth sample and its drift between them;
- against the logged BG_ESTIMATE (the daemon's own estimate): the largest difference in
  position and velocity. For `baseline` on an exact lockstep log this is the replay's own
  check: it is ~0 when the replay reproduces the daemon's estimator.

Written by hand (no library replays a bgloco log through its estimator).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bgloco.messages import bglcm, channels
from bgloco.tools.log_tools import RUN_CONFIG_CHANNEL, sim_section


@dataclass
class ReplayFigures:
    """One config's replay (see the module docstring); m, m/s."""

    name: str
    ticks: int
    vel_rms: float | None = None          # vs truth, |v_WB error| RMS
    vel_z_rms: float | None = None
    z_err_first: float | None = None      # estimate z - true z at the first / last truth sample
    z_err_last: float | None = None
    z_drift: float | None = None          # z_err_last - z_err_first
    truth_samples: int = 0
    max_dp_vs_logged: float | None = None  # vs the daemon's logged estimate
    max_dv_vs_logged: float | None = None
    logged_samples: int = 0
    config: dict = field(default_factory=dict)


def _events(path: Path):
    import lcm

    if not path.is_file():
        raise FileNotFoundError(f"no log file {path}")
    log = lcm.EventLog(str(path), "r")
    try:
        for e in log:
            yield e.channel, e.data
    finally:
        log.close()


def _run_config(path: Path) -> dict:
    for ch, data in _events(path):
        if ch == RUN_CONFIG_CHANNEL:
            try:
                return json.loads(data)
            except (ValueError, UnicodeDecodeError):
                return {}
    return {}


def baseline_config(robot: str, controller: str):
    """The estimator settings the controller ran with (walk: robots/<robot>/walk.toml's
    [estimator] over WalkConfig's; stand / hold: EstimatorConfig's defaults).
    $BGLOCO_WALK_CONFIG is not read: the log does not say what it held."""
    from bgloco.daemon.estimator import EstimatorConfig

    if controller == "walk":
        import os

        from bgloco import robots
        from bgloco.daemon.walk import walk_config_from_env

        saved = os.environ.pop("BGLOCO_WALK_CONFIG", None)
        try:
            return walk_config_from_env(robots.load(robot).dir).estimator
        finally:
            if saved is not None:
                os.environ["BGLOCO_WALK_CONFIG"] = saved
    return EstimatorConfig()


def load_config(path: str | Path, base):
    """EstimatorConfig: the keys of TOML/JSON file `path` over `base` (unknown keys are an error
    that names them: bgloco.tools.typed_config)."""
    import tomllib

    from bgloco.daemon.estimator import EstimatorConfig
    from bgloco.tools import typed_config

    path = Path(path)
    typed_config.load(EstimatorConfig, path)  # unknown keys, wrong types, unreadable file: named errors
    text = path.read_text()
    over = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    return typed_config.from_dict(EstimatorConfig, {**typed_config.to_dict(base), **over})


def log_context(path: str | Path, robot: str | None = None, controller: str | None = None):
    """(robot, controller, baseline EstimatorConfig) of log `path`: the given names, else the
    log's run config (BGLOCO_RUN_CONFIG), else tello / walk."""
    sim = sim_section(_run_config(Path(path)))
    robot = robot or sim.get("robot") or "tello"
    controller = controller or sim.get("controller") or "walk"
    return robot, controller, baseline_config(robot, controller)


def replay(path: str | Path, configs: dict | None = None, *, robot: str | None = None,
           controller: str | None = None) -> dict:
    """Replay the estimator on log `path` once per config ({name: EstimatorConfig}; `baseline`
    is always run) and return the report (see the module docstring) as a dict."""
    from bgloco import robots
    from bgloco.daemon.estimator import StateEstimator
    from bgloco.daemon.tasks import wbc_model_from_robot

    path = Path(path)
    robot, controller, base = log_context(path, robot, controller)
    runs = {"baseline": base, **(configs or {})}

    # one pass over the log: the ticks' inputs (state, newest IMU before it), the logged
    # estimates by utime, the truth by utime
    ticks: list[tuple[int, np.ndarray, np.ndarray, bglcm.imu_t]] = []
    logged: dict[int, bglcm.estimate_t] = {}
    truth: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    imu = None
    for ch, data in _events(path):
        if ch == channels.IMU:
            imu = bglcm.imu_t.decode(data)
        elif ch == channels.JOINT_STATE:
            if imu is None:
                continue
            js = bglcm.joint_state_t.decode(data)
            if ticks and ticks[-1][0] == js.utime:
                continue  # a re-sent state (lockstep start-up): one tick
            ticks.append((js.utime, np.array(js.q), np.array(js.qd), imu))
        elif ch == channels.ESTIMATE:
            m = bglcm.estimate_t.decode(data)
            logged[m.utime] = m
        elif ch == channels.SIM_TRUTH:
            m = bglcm.sim_truth_t.decode(data)
            truth[m.utime] = (np.array(m.qpos[0:3]), np.array(m.qvel[0:3]))
    if not ticks:
        raise ValueError(f"{path}: no BG_JOINT_STATE after a BG_IMU: nothing to replay")
    if not logged:
        raise ValueError(f"{path}: no BG_ESTIMATE: the contact flags the filter used are not in the log")
    first_contact = min(logged)
    contact_at = []
    held = None
    own = 0
    for utime, *_ in ticks:
        m = logged.get(utime)
        if m is not None:
            held = np.array(m.contact, bool)
            own += 1
        contact_at.append(held if held is not None else np.ones(4, bool))

    wbc = wbc_model_from_robot(robots.load(robot))
    results = []
    for name, cfg in runs.items():
        est = StateEstimator(wbc, cfg)
        u0, q0, qd0, m0 = ticks[0]
        est.reset(u0 * 1e-6, q0, qd0, np.array(m0.quat), np.array(m0.gyro), np.ones(4, bool))
        ev, ez, dp, dv = [], [], [], []
        for (utime, q, qd, m), contact in zip(ticks, contact_at):
            o = est.step(utime * 1e-6, q, qd, np.array(m.quat), np.array(m.gyro), np.array(m.accel), contact)
            tr = truth.get(utime)
            if tr is not None:
                ev.append(o.v_WB - tr[1])
                ez.append(float(o.p_WB[2] - tr[0][2]))
            lg = logged.get(utime)
            if lg is not None:
                dp.append(float(np.max(np.abs(o.p_WB - np.array(lg.p_WB)))))
                dv.append(float(np.max(np.abs(o.v_WB - np.array(lg.v_WB)))))
        f = ReplayFigures(name, len(ticks), truth_samples=len(ev), logged_samples=len(dp),
                          config=_asdict(cfg))
        if ev:
            e = np.array(ev)
            f.vel_rms = float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))
            f.vel_z_rms = float(np.sqrt(np.mean(e[:, 2] ** 2)))
            f.z_err_first, f.z_err_last = ez[0], ez[-1]
            f.z_drift = ez[-1] - ez[0]
        if dp:
            f.max_dp_vs_logged, f.max_dv_vs_logged = max(dp), max(dv)
        results.append(f)
    return {
        "log": str(path),
        "robot": robot,
        "controller": controller,
        "ticks": len(ticks),
        "ticks_with_logged_contact": own,
        "contact_exact": own == len(ticks),
        "first_estimate_utime": first_contact,
        "truth_samples": len(truth),
        "replays": [_asdict(f) for f in results],
    }


def _asdict(obj) -> dict:
    from bgloco.tools import typed_config

    return typed_config.to_dict(obj)


def format_report(r: dict) -> str:
    lines = [f"{r['log']}: {r['robot']}, {r['controller']} controller, {r['ticks']} ticks; contact flags "
             + ("exact (a BG_ESTIMATE every tick)" if r["contact_exact"] else
                f"held between estimates ({r['ticks_with_logged_contact']} of {r['ticks']} ticks have their own)"),
             f"{'config':<20} {'v RMS':>8} {'vz RMS':>8} {'z drift':>9} {'z err end':>10} {'max |dp| vs log':>16} "
             f"{'max |dv| vs log':>16}"]

    def num(x, scale=1.0, fmt="{:.4f}"):
        return "-" if x is None or not math.isfinite(x) else fmt.format(x * scale)

    for f in r["replays"]:
        lines.append(f"{f['name']:<20} {num(f['vel_rms']):>8} {num(f['vel_z_rms']):>8} "
                     f"{num(f['z_drift'], 1e3, '{:+.1f} mm'):>9} {num(f['z_err_last'], 1e3, '{:+.1f} mm'):>10} "
                     f"{num(f['max_dp_vs_logged'], 1.0, '{:.2e}'):>16} {num(f['max_dv_vs_logged'], 1.0, '{:.2e}'):>16}")
    if not r["truth_samples"]:
        lines.append("(no BG_SIM_TRUTH in the log: the figures against the truth are left out)")
    return "\n".join(lines)


def main(args) -> int:
    import sys

    from bgloco.tools.benchmarks import write_json

    try:
        robot, controller, base = log_context(args.log, args.robot, args.controller)
        configs = {}
        for p in args.config or ():
            name = Path(p).stem
            if name in configs or name == "baseline":
                name = f"{name}_{len(configs) + 1}"
            configs[name] = load_config(p, base)
        report = replay(args.log, configs, robot=robot, controller=controller)
    except (FileNotFoundError, ValueError, OSError) as exc:
        print(f"bgloco log estimator: {exc}", file=sys.stderr)
        return 2
    print(format_report(report))
    if args.json:
        write_json(args.json, report)
    return 0


def add_arguments(p) -> None:
    p.add_argument("log", metavar="LOG", help="lcm-logger file (a bgloco sim --log, or a robot's)")
    p.add_argument("--config", action="append", metavar="EST.toml",
                   help="EstimatorConfig keys (TOML/JSON) over the baseline's; repeat to compare several")
    p.add_argument("--robot", help="robot (default: the log's run config, else tello)")
    p.add_argument("--controller", help="whose estimator settings are the baseline (default: the log's run config)")
    p.add_argument("--json", metavar="OUT", help="write the report as JSON here (with a machine line)")
    p.set_defaults(func=main)
