"""Log analysis of lcm-logger files (read with `lcm.EventLog`): summary, CSV export, plots.

`summarize_log(path)` gives, per channel: message count, rate, median period, the largest
gap between consecutive messages (and when), how many gaps exceed 3x the median period,
and bytes; plus the log's duration. Times are the logger's receive timestamps
(`event.timestamp`, microseconds of the logging host's wall clock), so in lockstep the
rates are wall-clock rates, not simulated-time rates.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

GAP_FACTOR = 3.0
"""A gap is counted when an inter-message interval exceeds GAP_FACTOR x the median period."""


@dataclass(frozen=True)
class ChannelStats:
    """One channel of a log (times in s from the log's first event)."""

    channel: str
    count: int                  # messages
    bytes: int                  # payload bytes
    first_s: float              # first message time
    last_s: float               # last message time
    rate_hz: float              # (count - 1) / (last - first); 0 for fewer than 2 messages
    median_period_s: float      # median inter-message interval; 0 for fewer than 2 messages
    max_gap_s: float            # largest inter-message interval
    max_gap_at_s: float         # time of the message that ended the largest gap
    gaps_over_3x_median: int    # intervals > GAP_FACTOR x median period


@dataclass(frozen=True)
class LogSummary:
    """A whole log."""

    path: str
    events: int                 # messages on all channels
    duration_s: float           # last - first event time
    start_utime: int            # first event's timestamp, microseconds
    channels: tuple[ChannelStats, ...]   # sorted by channel name

    def channel(self, name: str) -> ChannelStats | None:
        for c in self.channels:
            if c.channel == name:
                return c
        return None

    def counts(self) -> dict[str, int]:
        return {c.channel: c.count for c in self.channels}

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _channel_stats(name: str, t_us: np.ndarray, nbytes: int, t0: int) -> ChannelStats:
    t = (t_us - t0) * 1e-6
    count = t.shape[0]
    if count < 2:
        return ChannelStats(name, count, nbytes, float(t[0]), float(t[-1]), 0.0, 0.0, 0.0,
                            float(t[0]), 0)
    dt = np.diff(t)
    span = t[-1] - t[0]
    median = float(np.median(dt))
    i = int(np.argmax(dt))
    gaps = int(np.count_nonzero(dt > GAP_FACTOR * median)) if median > 0 else int(np.count_nonzero(dt > 0))
    return ChannelStats(
        channel=name, count=count, bytes=nbytes, first_s=float(t[0]), last_s=float(t[-1]),
        rate_hz=(count - 1) / span if span > 0 else 0.0, median_period_s=median,
        max_gap_s=float(dt[i]), max_gap_at_s=float(t[i + 1]), gaps_over_3x_median=gaps)


def summarize_log(path: str | Path) -> LogSummary:
    """Read an lcm-logger file and summarise it per channel."""
    import lcm

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no log file {path}")
    times: dict[str, list[int]] = {}
    sizes: dict[str, int] = {}
    log = lcm.EventLog(str(path), "r")
    try:
        for event in log:
            times.setdefault(event.channel, []).append(event.timestamp)
            sizes[event.channel] = sizes.get(event.channel, 0) + len(event.data)
    finally:
        log.close()
    if not times:
        return LogSummary(str(path), 0, 0.0, 0, ())
    arrays = {c: np.asarray(v, dtype=np.int64) for c, v in times.items()}
    t0 = min(int(a.min()) for a in arrays.values())
    t1 = max(int(a.max()) for a in arrays.values())
    stats = tuple(_channel_stats(c, np.sort(arrays[c]), sizes[c], t0) for c in sorted(arrays))
    return LogSummary(path=str(path), events=sum(s.count for s in stats),
                      duration_s=(t1 - t0) * 1e-6, start_utime=t0, channels=stats)


def format_summary(summary: LogSummary) -> str:
    """A readable table of a LogSummary."""
    lines = [f"log {summary.path}: {summary.events} messages, {summary.duration_s:.3f} s, "
             f"{len(summary.channels)} channels"]
    header = (f"  {'channel':<18} {'count':>8} {'rate Hz':>9} {'median ms':>10} "
              f"{'max gap ms':>11} {'at s':>8} {'gaps>3x':>8} {'kB':>9}")
    lines.append(header)
    for c in summary.channels:
        lines.append(f"  {c.channel:<18} {c.count:>8d} {c.rate_hz:>9.1f} {c.median_period_s*1e3:>10.3f} "
                     f"{c.max_gap_s*1e3:>11.3f} {c.max_gap_at_s:>8.3f} {c.gaps_over_3x_median:>8d} "
                     f"{c.bytes/1e3:>9.1f}")
    return "\n".join(lines)


def write_json(summary: LogSummary, out: str | Path) -> None:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(summary.to_dict(), indent=2) + "\n")


# ============================================================================ reading
RUN_CONFIG_CHANNEL = "BGLOCO_RUN_CONFIG"
"""Log-only first event of a `bgloco sim` log: the run's effective config (JSON)."""


@dataclass
class LogData:
    """Every event of a log grouped by channel: (logger timestamp, s from the first event, bytes)."""

    path: str
    start_utime: int
    events: dict[str, list[tuple[float, bytes]]]
    run_config: dict | None

    def decoded(self, channel: str):
        """[(log time s, message)] of `channel` with its bglcm type ([] if absent or unknown);
        messages that do not decode are skipped."""
        cls = channel_type(channel)
        if cls is None:
            return []
        out = []
        for t, data in self.events.get(channel, ()):
            try:
                out.append((t, cls.decode(data)))
            except Exception:  # a corrupt event: skip it
                continue
        return out


def channel_type(channel: str):
    """The bglcm type of a bgloco channel (None for others)."""
    from bgloco.messages import CHANNELS

    c = CHANNELS.get(channel)
    return c.type if c is not None else None


def read_log(path: str | Path) -> LogData:
    """Read an lcm-logger file into memory, grouped by channel."""
    import lcm

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no log file {path}")
    raw: list[tuple[int, str, bytes]] = []
    log = lcm.EventLog(str(path), "r")
    try:
        for e in log:
            raw.append((e.timestamp, e.channel, e.data))
    finally:
        log.close()
    t0 = min((r[0] for r in raw), default=0)
    events: dict[str, list[tuple[float, bytes]]] = {}
    run_config = None
    for ts, ch, data in raw:
        if ch == RUN_CONFIG_CHANNEL and run_config is None:
            try:
                run_config = json.loads(data)
            except (ValueError, UnicodeDecodeError):
                run_config = None
        events.setdefault(ch, []).append(((ts - t0) * 1e-6, data))
    return LogData(str(path), t0, events, run_config)


# ============================================================================ export
def flatten(msg, prefix: str = "") -> dict:
    """Field name -> scalar for one LCM message; array elements get index suffixes
    (`q_0`, `f_W_3_2` for f_W[3][2]); nested messages are prefixed with their field name."""
    out: dict = {}
    for name in msg.__slots__:
        _flatten_value(getattr(msg, name), prefix + name, out)
    return out


def _flatten_value(value, key: str, out: dict) -> None:
    if hasattr(value, "__slots__") and hasattr(type(value), "__typenames__"):
        out.update(flatten(value, key + "_"))
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _flatten_value(v, f"{key}_{i}", out)
    elif isinstance(value, bool):
        out[key] = int(value)
    else:
        out[key] = value


def export_csv(path: str | Path, out_dir: str | Path) -> dict[str, Path]:
    """One CSV per decodable channel in `out_dir` (`<CHANNEL>.csv`: `log_time_s` (logger
    receive time, s from the first event), then the flattened fields); the run config
    event as `<BGLOCO_RUN_CONFIG>.json`. Variable-length arrays: the columns are the union
    over the log; a message with fewer elements leaves those cells empty. Channels that
    are not bgloco types (e.g. LCM_SELF_TEST) are skipped. Returns channel -> file written."""
    import csv

    data = read_log(path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    for channel in sorted(data.events):
        if channel == RUN_CONFIG_CHANNEL:
            if data.run_config is not None:
                p = out / f"{channel}.json"
                p.write_text(json.dumps(data.run_config, indent=2, sort_keys=True) + "\n")
                written[channel] = p
            continue
        msgs = data.decoded(channel)
        if not msgs:
            continue
        columns: dict[str, None] = {"log_time_s": None}
        rows = []
        for t, m in msgs:
            row = flatten(m)
            for k in row:
                if k not in columns:
                    columns[k] = None
            rows.append((t, row))
        p = out / f"{channel}.csv"
        with open(p, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(list(columns))
            keys = list(columns)[1:]
            for t, row in rows:
                w.writerow([f"{t:.6f}"] + [_cell(row.get(k, "")) for k in keys])
        written[channel] = p
    return written


def _cell(v):
    if isinstance(v, float):
        return repr(v)
    return v


# ============================================================================ plots
PLOTS = ("com", "forces", "footsteps", "crossing", "tick_time")
"""The figures `plot_log` writes, as `<prefix><name>.png`."""


def _rpy_from_quat(q) -> np.ndarray:
    """(3,) roll, pitch, yaw (Z-Y-X), rad, from a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.array([roll, pitch, yaw])


def _missing_note(ax, lines: list[str]) -> None:
    if lines:
        ax.text(0.01, 0.02, "\n".join(lines), transform=ax.transAxes, fontsize=8, color="0.35",
                va="bottom", ha="left", bbox=dict(boxstyle="round", fc="0.96", ec="0.8"))


def _figure_note(fig, lines: list[str]) -> None:
    """What the log lacks, in a box along the bottom of the figure."""
    if lines:
        fig.text(0.01, 0.01, "missing: " + "; ".join(lines), fontsize=8, color="0.3", va="bottom",
                 ha="left", bbox=dict(boxstyle="round", fc="0.96", ec="0.8"))


def _min_span(ax, span: float) -> None:
    """Widen the y range to at least `span` around its centre (numerical noise of a still
    quantity must not look like motion)."""
    lo, hi = ax.get_ylim()
    if hi - lo < span:
        c = 0.5 * (lo + hi)
        ax.set_ylim(c - span / 2, c + span / 2)


def sim_section(run_config: dict | None) -> dict:
    """The run config event's "sim" table (robot, course, seed, mode, controller, ...); {} if
    there is none."""
    sim = (run_config or {}).get("sim")
    return sim if isinstance(sim, dict) else {}


def _run_info(data: LogData) -> tuple[str, str]:
    """(robot, title line) from the run config event."""
    rc = data.run_config or {}
    sim = sim_section(rc)
    robot = sim.get("robot") or rc.get("robot") or ""
    parts = [f"{k} {sim[k]}" for k in ("robot", "course", "seed", "mode", "controller") if k in sim]
    return robot, (", ".join(parts) if parts else "no run config event in the log")


def _course(data: LogData):
    """(Course | None, how it was found)."""
    from bgloco.sim_harness import courses

    rc = data.run_config or {}
    sim = sim_section(rc)
    for src in (rc, sim):
        text = src.get("course_json")
        if text:
            try:
                return courses.Course.from_json(text), "course JSON of the run config"
            except Exception as exc:  # noqa: BLE001 - reported in the figure
                return None, f"course JSON unreadable: {exc}"
    if "course" in sim:
        try:
            return (courses.resolve(sim["course"], int(sim.get("seed", 0))),
                    f"course '{sim['course']}' seed {sim.get('seed', 0)} regenerated "
                    "(no course JSON in the run config)")
        except Exception as exc:  # noqa: BLE001
            return None, f"course '{sim['course']}' not resolvable: {exc}"
    return None, "no course in the log (no run config event)"


def _series(pairs, fn):
    """(t (k,), values (k, ...)) from [(t, msg)] with fn(msg) -> array; utime seconds."""
    if not pairs:
        return np.zeros(0), np.zeros((0,))
    t = np.array([m.utime * 1e-6 for _t, m in pairs])
    v = np.array([fn(m) for _t, m in pairs], dtype=float)
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def plot_log(path: str | Path, out_dir: str | Path, prefix: str = "log_", dpi: int = 110) -> list[Path]:
    """Write the PNGs of PLOTS for one log into `out_dir`; return their paths.

    What each shows (times: the messages' utime, s: simulated time in lockstep):
    - com: CoM x, y, z and body roll, pitch, yaw: ground truth (BG_SIM_TRUTH), the
      estimate (BG_ESTIMATE) and the MPC plan (BG_MPC_PLAN, knot 0 as a line and a few
      whole horizons as thin lines);
    - forces: vertical reaction force per contact point: after the WBC QP (BG_WBC f_W)
      and as planned (BG_MPC_PLAN f_W, knot 0), with the robot's weight m g on the total;
    - footsteps: the course's terrain profile (gaps shaded) with the feet's path from the
      ground truth (forward kinematics of BG_SIM_TRUTH.qpos on the robot's MJCF), their
      touchdowns (BG_SIM_TRUTH.foot_contact rising edges), the CoM path, and the policy's
      chosen footholds (BG_POLICY step_x_*) where present;
    - crossing: one obstacle crossing over the course's x (`_crossing_figure`): footsteps over
      the terrain profile with the planner's gait per action, CoM height, forward speed with
      the planner's v_des, and the contact schedule (planned per toe/heel point, actual per foot);
    - tick_time: histogram of the daemon's tick runtime (BG_STATUS.last_runtime, sampled
      at the status rate) and of the state -> command latency from the logger's receive
      times (BG_JOINT_STATE seq matched to BG_JOINT_COMMAND.state_seq: every tick).
    Whatever a log lacks is named in the figure, never silently left out.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bgloco.messages import channels as ch

    data = read_log(path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    robot_name, title = _run_info(data)
    title = f"{Path(path).name}: {title}"
    truth = data.decoded(ch.SIM_TRUTH)
    est = data.decoded(ch.ESTIMATE)
    plan = data.decoded(ch.MPC_PLAN)
    wbc = data.decoded(ch.WBC)
    policy = data.decoded(ch.POLICY)
    status = data.decoded(ch.STATUS)
    written = []

    def save(fig, name):
        p = out / f"{prefix}{name}.png"
        fig.savefig(p, dpi=dpi)
        plt.close(fig)
        written.append(p)

    # ------------------------------------------------------------------ CoM + orientation
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
    fig.suptitle(f"CoM and orientation vs the MPC plan\n{title}", fontsize=10)
    labels = [("CoM x [m]", "CoM y [m]", "CoM z [m]"), ("roll [rad]", "pitch [rad]", "yaw [rad]")]
    missing = []
    tt, p_t = _series(truth, lambda m: m.p_WCoM)
    _, r_t = _series(truth, lambda m: _rpy_from_quat(m.qpos[3:7]))
    te, p_e = _series(est, lambda m: m.p_WCoM)
    _, r_e = _series(est, lambda m: _rpy_from_quat(m.quat_WB))
    plan_ok = [(t, m) for t, m in plan if m.num_knots > 0]
    tp, p_p = _series(plan_ok, lambda m: m.p_WCoM[0])
    _, r_p = _series(plan_ok, lambda m: m.rpy_WB[0])
    if not truth:
        missing.append("BG_SIM_TRUTH (ground truth): not in this log")
    if not est:
        missing.append("BG_ESTIMATE (state estimate): not in this log")
    if not plan_ok:
        missing.append("BG_MPC_PLAN (MPC plan): not in this log" + (
            " (the hold controller plans nothing)" if "hold" in title else ""))
    for row in range(2):
        for k in range(3):
            ax = axes[row, k]
            vals = [(tt, p_t, r_t, "truth", dict(color="k", lw=1.4)),
                    (te, p_e, r_e, "estimate", dict(color="tab:blue", lw=1.0)),
                    (tp, p_p, r_p, "MPC plan (knot 0)", dict(color="tab:orange", lw=1.0, ls="--"))]
            for t, p, r, lab, style in vals:
                if t.size:
                    ax.plot(t, (p if row == 0 else r)[:, k], label=lab, **style)
            if plan_ok:   # a few whole horizons
                step = max(1, len(plan_ok) // 8)
                for _t, m in plan_ok[::step]:
                    th = m.utime * 1e-6 + np.asarray(m.t_knot)
                    arr = np.array(m.p_WCoM if row == 0 else m.rpy_WB)[:, k]
                    ax.plot(th, arr, color="tab:orange", lw=0.6, alpha=0.5)
            ax.set_ylabel(labels[row][k])
            ax.grid(alpha=0.3)
            ax.ticklabel_format(axis="y", useOffset=False)
            _min_span(ax, 0.02 if row == 0 else 0.02)   # >= 2 cm / 0.02 rad
            if row == 1:
                ax.set_xlabel("t [s]")
    handles, labs = axes[0, 0].get_legend_handles_labels()
    if handles:
        axes[0, 0].legend(handles, labs, fontsize=8, loc="best")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    _figure_note(fig, missing)
    save(fig, "com")

    # ------------------------------------------------------------------ reaction forces
    contact_names = ("left toe", "left heel", "right toe", "right heel")
    fig, axes = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True, gridspec_kw=dict(height_ratios=[2, 1]))
    fig.suptitle(f"Vertical reaction forces per contact point\n{title}", fontsize=10)
    missing = []
    colors = ("tab:blue", "tab:cyan", "tab:red", "tab:pink")
    wbc_ok = [(t, m) for t, m in wbc if m.num_contacts > 0]
    plan_f = [(t, m) for t, m in plan_ok if m.num_contacts > 0]
    tw, fw = _series(wbc_ok, lambda m: [f[2] for f in m.f_W])
    tpf, fp = _series(plan_f, lambda m: [f[2] for f in m.f_W[0]])
    for k in range(fw.shape[1] if fw.ndim == 2 else 0):
        axes[0].plot(tw, fw[:, k], color=colors[k % 4], lw=1.0,
                     label=f"WBC {contact_names[k] if k < 4 else k}")
    for k in range(fp.shape[1] if fp.ndim == 2 else 0):
        axes[0].plot(tpf, fp[:, k], color=colors[k % 4], lw=0.9, ls="--",
                     label=f"MPC {contact_names[k] if k < 4 else k}")
    if not wbc_ok:
        missing.append("BG_WBC (forces after the WBC QP): not in this log")
    if not plan_f:
        missing.append("BG_MPC_PLAN (planned forces): not in this log")
    weight = None
    if robot_name:
        try:
            from bgloco import robots

            weight = float(robots.load(robot_name).srbd.mass) * 9.81
        except Exception:  # noqa: BLE001 - the weight line is a help, not a requirement
            weight = None
    if fw.ndim == 2 and fw.size:
        axes[1].plot(tw, fw.sum(axis=1), color="k", lw=1.0, label="WBC total")
    if fp.ndim == 2 and fp.size:
        axes[1].plot(tpf, fp.sum(axis=1), color="tab:orange", lw=1.0, ls="--", label="MPC total")
    if weight:
        axes[1].axhline(weight, color="0.5", lw=0.8, ls=":", label=f"m g = {weight:.0f} N")
    if truth:   # the time axis of the run, so an empty figure still shows its span
        axes[1].set_xlim(tt[0], tt[-1])
    axes[0].set_ylabel("f_z [N]")
    axes[1].set_ylabel("total f_z [N]")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, ncol=4, loc="upper right")
    if not wbc_ok and not plan_f:
        axes[0].text(0.5, 0.5, "no reaction forces in this log\n(BG_WBC and BG_MPC_PLAN absent: the "
                     "controller that ran publishes neither)", transform=axes[0].transAxes, ha="center",
                     va="center", fontsize=11, color="0.35")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    _figure_note(fig, missing)
    save(fig, "forces")

    # ------------------------------------------------------------------ footsteps
    fig, ax = plt.subplots(figsize=(13, 4.8))
    fig.suptitle(f"Footsteps over the terrain profile\n{title}", fontsize=10)
    missing = []
    course, how = _course(data)
    x_lo, x_hi = -0.5, 1.5
    feet = _feet_from_truth(truth, robot_name, missing)
    if truth:
        x_lo, x_hi = min(x_lo, p_t[:, 0].min() - 0.3), max(x_hi, p_t[:, 0].max() + 1.0)
    z_top = float(p_t[:, 2].max()) + 0.1 if truth else 1.0
    z_bot = -0.3
    if course is not None:
        x_hi = max(x_hi, course.length + 0.3)
        z_bot = _draw_terrain(ax, course, x_lo, x_hi, 4000, below=0.25)
        ax.text(0.99, 0.97, f"course {course.name} ({course.length:.2f} m): {how}", transform=ax.transAxes,
                ha="right", va="top", fontsize=8, color="0.35")
    else:
        missing.append(f"terrain: {how}")
    if truth:
        ax.plot(p_t[:, 0], p_t[:, 2], color="k", lw=1.2, label="CoM (truth)")
        ax.plot(p_t[0, 0], p_t[0, 2], "o", color="k", ms=4)
    _draw_feet(ax, feet, " (truth)", dx=0.01, ms=8)
    if not truth:
        missing.append("BG_SIM_TRUTH (feet, contacts): not in this log")
    if policy:
        xs_l = [m.step_x_left for _t, m in policy]
        xs_r = [m.step_x_right for _t, m in policy]
        ax.plot(xs_l, [z_bot + 0.08] * len(xs_l), "|", color="tab:blue", ms=12,
                label=f"policy step_x_left ({len(policy)} actions; stance-foot frame)")
        ax.plot(xs_r, [z_bot + 0.12] * len(xs_r), "|", color="tab:red", ms=12, label="policy step_x_right")
    else:
        missing.append("BG_POLICY (the policy's footholds): not in this log")
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(z_bot, z_top)
    ax.set_xlabel("x [m] (world)")
    ax.set_ylabel("z [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="center right", ncol=2, framealpha=0.9)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    _figure_note(fig, missing)
    save(fig, "footsteps")

    # ------------------------------------------------------------------ crossing
    save(_crossing_figure(plt, title, course, how, truth, est, plan_ok, policy, feet), "crossing")

    # ------------------------------------------------------------------ tick time
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
    fig.suptitle(f"Daemon tick time\n{title}", fontsize=10)
    period = status[-1][1].period if status else 0.002
    runtimes = np.array([m.last_runtime for _t, m in status if m.tick > 0]) * 1e3
    ax = axes[0]
    if runtimes.size:
        ax.hist(runtimes, bins=60, color="tab:blue", alpha=0.8)
        ax.axvline(period * 1e3, color="tab:red", ls="--", lw=1, label=f"period {period * 1e3:.1f} ms")
        last = status[-1][1]
        ax.set_title(f"BG_STATUS.last_runtime: {runtimes.size} samples (1 per status message)\n"
                     f"p50 {np.median(runtimes):.3f} ms, p99 {np.percentile(runtimes, 99):.3f} ms, "
                     f"max over all ticks {last.max_runtime * 1e3:.2f} ms, {last.overruns} overruns "
                     f"in {last.tick} ticks", fontsize=9)
        ax.set_yscale("log")
        ax.legend(fontsize=8)
    else:
        _missing_note(ax, ["BG_STATUS: not in this log"])
    ax.set_xlabel("tick runtime [ms]")
    ax.set_ylabel("count")
    ax.grid(alpha=0.3)
    lat = _state_command_latency(data) * 1e3
    ax = axes[1]
    if lat.size:
        ax.hist(np.clip(lat, 0, np.percentile(lat, 99.9)), bins=80, color="tab:green", alpha=0.8)
        ax.axvline(period * 1e3, color="tab:red", ls="--", lw=1, label=f"period {period * 1e3:.1f} ms")
        ax.set_title(f"state -> command latency (logger receive times, every tick): {lat.size} ticks\n"
                     f"p50 {np.median(lat):.3f} ms, p99 {np.percentile(lat, 99):.3f} ms, max {lat.max():.2f} ms "
                     "(tick + LCM both ways; > p99.9 in the last bin)", fontsize=9)
        ax.set_yscale("log")
        ax.legend(fontsize=8)
    else:
        _missing_note(ax, ["BG_JOINT_STATE / BG_JOINT_COMMAND pairs: not in this log"])
    ax.set_xlabel("latency [ms]")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save(fig, "tick_time")
    return written



def _draw_terrain(ax, course, x_lo: float, x_hi: float, n: int, below: float) -> float:
    """The course's height profile over [x_lo, x_hi] (n samples), gaps shaded, obstacles named;
    returns the plot's bottom (`below` under the lowest rim)."""
    xs = np.linspace(x_lo, x_hi, n)
    rims = course.support_height_at(xs)
    z_bot = float(rims.min()) - below
    hs = np.maximum(course.height_at(xs), z_bot)
    ax.fill_between(xs, hs, z_bot, color="0.85", label="terrain")
    ax.plot(xs, hs, color="0.4", lw=1.0)
    gaps = course.is_gap(xs)
    if np.any(gaps):
        ax.fill_between(xs, z_bot, rims, where=gaps, color="tab:red", alpha=0.25, label="gap")
    for o in course.obstacles:
        if o.x_end > x_lo and o.x_start < x_hi:
            ax.text(0.5 * (o.x_start + o.x_end), z_bot + 0.02, o.kind, ha="center", va="bottom",
                    fontsize=8, color="0.3")
    return z_bot


def _draw_feet(ax, feet: dict, suffix: str, dx: float, ms: float) -> None:
    """Each foot's sole path and its touchdowns (`_feet_from_truth`), the left's markers shifted
    by -dx and the right's by +dx so that coincident ones stay apart."""
    for side, color, mk, sx in (("left", "tab:blue", "v", -dx), ("right", "tab:red", "^", dx)):
        f = feet.get(side)
        if f is None:
            continue
        ax.plot(f["p"][:, 0], f["p"][:, 2], color=color, lw=0.9, alpha=0.8, label=f"{side} sole{suffix}")
        td = f["touchdowns"]
        if len(td):
            ax.plot(f["p"][td, 0] + sx, f["p"][td, 2] + 0.03, mk, color=color, ms=ms, ls="none",
                    label=f"{side} touchdowns ({len(td)})")


_GAIT_NAMES = {0: "walk", 1: "leap", 2: "jump"}     # policy_t.GAIT_*
_GAIT_COLORS = {0: "tab:green", 1: "tab:purple", 2: "tab:orange"}


def index_runs(flag: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index runs [a, b) where `flag` (k,) is True."""
    d = np.diff(np.r_[0, np.asarray(flag, bool).astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _runs(t: np.ndarray, flag: np.ndarray) -> list[tuple[float, float]]:
    """(t_start, t_end) of each run of True in flag (k,) sampled at t (k,); a run ends at the
    next sample's time (or its own last sample)."""
    if not t.size:
        return []
    return [(float(t[a]), float(t[min(b, t.size - 1)])) for a, b in index_runs(flag)]


def _crossing_figure(plt, title, course, how, truth, est, plan_ok, policy, feet):
    """One crossing on a common x axis (world x, m: time series are drawn at the truth CoM's x
    at their time): (1) the terrain profile, the soles' paths and touchdowns, the CoM path and
    the gait of each planner action at the CoM's x when it was chosen; (2) CoM height (truth,
    estimate, MPC knot 0); (3) forward CoM speed (truth, estimate) and the planner's v_des;
    (4) the contact schedule: planned per toe/heel point (MPC plan, knot 0), actual per foot
    (BG_SIM_TRUTH.foot_contact). Spans with no planned contact (flight) are shaded in all."""
    fig, axes = plt.subplots(4, 1, figsize=(13, 10), sharex=True,
                             gridspec_kw=dict(height_ratios=[2.2, 1, 1, 1.1]))
    fig.suptitle(f"One crossing: footsteps, CoM height and speed, contact schedule\n{title}", fontsize=10)
    missing = []
    if not truth:
        for ax in axes:
            _missing_note(ax, ["BG_SIM_TRUTH (ground truth, the figure's x axis): not in this log"])
        _figure_note(fig, ["BG_SIM_TRUTH"])
        return fig
    tt, p_t = _series(truth, lambda m: m.p_WCoM)
    _, v_t = _series(truth, lambda m: m.v_WCoM)
    _, fc = _series(truth, lambda m: [float(c) for c in m.foot_contact])

    def at_x(t):
        return np.interp(t, tt, p_t[:, 0])

    x_lo, x_hi = float(p_t[:, 0].min()) - 0.4, float(p_t[:, 0].max()) + 0.4
    # (1) footsteps over the terrain profile
    ax = axes[0]
    z_bot = -0.3
    if course is not None:
        z_bot = _draw_terrain(ax, course, x_lo, x_hi, 3000, below=0.2)
    else:
        missing.append(f"terrain: {how}")
    ax.plot(p_t[:, 0], p_t[:, 2], color="k", lw=1.2, label="CoM (truth)")
    _draw_feet(ax, feet, "", dx=0.0, ms=7)
    if not feet:
        missing.append("feet (forward kinematics of the truth)")
    z_top = float(p_t[:, 2].max()) + 0.12
    if policy:
        for t, m in sorted(((m.utime * 1e-6, m) for _t, m in policy), key=lambda p: p[0]):
            x = float(at_x(t))
            if x_lo <= x <= x_hi:
                ax.axvline(x, color=_GAIT_COLORS.get(m.gait, "0.5"), lw=0.6, alpha=0.5)
                ax.text(x, z_top - 0.02, _GAIT_NAMES.get(m.gait, str(m.gait)), rotation=90, fontsize=7,
                        ha="right", va="top", color=_GAIT_COLORS.get(m.gait, "0.5"))
    else:
        missing.append("BG_POLICY (the planner's actions)")
    ax.set_ylim(z_bot, z_top)
    ax.set_ylabel("z [m]")
    ax.legend(fontsize=7, loc="lower right", ncol=3, framealpha=0.9)
    # (2) CoM height, (3) forward speed
    te, p_e = _series(est, lambda m: m.p_WCoM)
    _, v_e = _series(est, lambda m: m.v_WCoM)
    ax = axes[1]
    ax.plot(p_t[:, 0], p_t[:, 2], color="k", lw=1.2, label="truth")
    if te.size:
        ax.plot(at_x(te), p_e[:, 2], color="tab:blue", lw=0.9, label="estimate")
    else:
        missing.append("BG_ESTIMATE")
    if plan_ok:
        tp, p_p = _series(plan_ok, lambda m: m.p_WCoM[0])
        ax.plot(at_x(tp), p_p[:, 2], color="tab:orange", lw=0.9, ls="--", label="MPC plan (knot 0)")
    ax.set_ylabel("CoM z [m]")
    ax.legend(fontsize=7, loc="best")
    ax = axes[2]
    ax.plot(p_t[:, 0], v_t[:, 0], color="k", lw=1.2, label="truth")
    if te.size:
        ax.plot(at_x(te), v_e[:, 0], color="tab:blue", lw=0.9, label="estimate")
    if policy:
        tq, vq = _series(policy, lambda m: m.v_des)
        ax.step(at_x(tq), vq, where="post", color="tab:green", lw=1.0, label="planner v_des")
    ax.set_ylabel("CoM v_x [m/s]")
    ax.legend(fontsize=7, loc="best")
    # (4) contact schedule
    ax = axes[3]
    names = ("L toe", "L heel", "R toe", "R heel")
    rows = []
    if plan_ok:
        tp, cp = _series(plan_ok, lambda m: [float(c) for c in m.contact[0]])
        for k, name in enumerate(names):
            rows.append((f"{name} (plan)", _runs(tp, cp[:, k] > 0.5), "tab:blue" if k < 2 else "tab:red"))
        flight = _runs(tp, cp.max(axis=1) < 0.5)
    else:
        missing.append("BG_MPC_PLAN (the planned contacts)")
        flight = []
    for k, side in enumerate(("left", "right")):
        rows.append((f"{side} (actual)", _runs(tt, fc[:, k] > 0.5), "0.3"))
    for i, (label, runs, color) in enumerate(rows):
        y = len(rows) - 1 - i
        ax.broken_barh([(at_x(a), max(at_x(b) - at_x(a), 1e-3)) for a, b in runs], (y - 0.35, 0.7),
                       color=color, alpha=0.75)
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([r[0] for r in reversed(rows)], fontsize=7)
    ax.set_ylim(-0.6, len(rows) - 0.4)
    ax.set_xlabel("x [m] (world; time series at the CoM's x)")
    for a in axes:
        for t0, t1 in flight:
            a.axvspan(at_x(t0), at_x(t1), color="tab:purple", alpha=0.12, lw=0)
        a.grid(alpha=0.3)
    if flight:
        axes[3].text(0.01, 1.02, f"shaded: no planned contact (flight), {len(flight)} span(s)",
                     transform=axes[3].transAxes, fontsize=7, color="tab:purple")
    axes[0].set_xlim(x_lo, x_hi)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    _figure_note(fig, missing)
    return fig


def _state_command_latency(data: LogData) -> np.ndarray:
    """Receive time of each command minus that of the state it answers (first time each
    state seq and each answer were logged), s."""
    from bgloco.messages import bglcm
    from bgloco.messages import channels as ch

    t_state: dict[int, float] = {}
    for t, d in data.events.get(ch.JOINT_STATE, ()):
        try:
            seq = bglcm.joint_state_t.decode(d).seq
        except Exception:
            continue
        t_state.setdefault(seq, t)
    lat = []
    seen = set()
    for t, d in data.events.get(ch.JOINT_COMMAND, ()):
        try:
            s = bglcm.joint_command_t.decode(d).state_seq
        except Exception:
            continue
        if s in t_state and s not in seen:
            seen.add(s)
            lat.append(t - t_state[s])
    return np.array(lat)


def _feet_from_truth(truth, robot_name: str, missing: list[str]) -> dict:
    """Per foot: world positions (k, 3) of the sole midpoint (toe/heel sites) from the truth
    qpos by MuJoCo forward kinematics, its true contact flags (k,), and the indices of
    touchdowns (contact rising edges); samples in utime order."""
    if not truth or not robot_name:
        return {}
    try:
        import mujoco

        from bgloco import robots

        robot = robots.load(robot_name)
        model = robot.mj_model
        data = mujoco.MjData(model)
        feet = robot.config.feet
    except Exception as exc:  # noqa: BLE001 - reported in the figure
        missing.append(f"feet: robot {robot_name!r} not loadable ({exc})")
        return {}
    extra = truth[0][1].nq - model.nq
    if extra not in (0, 7):
        missing.append(f"feet: truth has nq = {truth[0][1].nq}, the robot model {model.nq}")
        return {}
    # extra == 7: a carried box's free joint, after the robot's in the scene (sim_harness/scene.py)
    order = sorted(range(len(truth)), key=lambda i: truth[i][1].utime)
    sites = {side: (robot.mj_site_id[getattr(feet, side).toe], robot.mj_site_id[getattr(feet, side).heel])
             for side in ("left", "right")}
    pos = {side: np.zeros((len(order), 3)) for side in sites}
    contact = np.zeros((len(order), 2), dtype=bool)
    for j, i in enumerate(order):
        m = truth[i][1]
        data.qpos[:] = m.qpos[:model.nq]
        mujoco.mj_kinematics(model, data)
        for side, (a, b) in sites.items():
            pos[side][j] = 0.5 * (data.site_xpos[a] + data.site_xpos[b])
        contact[j] = m.foot_contact
    out = {}
    for k, side in enumerate(("left", "right")):
        c = contact[:, k]
        td = np.flatnonzero(c[1:] & ~c[:-1]) + 1
        if c[0]:
            td = np.r_[0, td]
        out[side] = {"p": pos[side], "touchdowns": td, "contact": c}
    return out
