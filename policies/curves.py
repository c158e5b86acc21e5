"""Learning curves of BG-policy training runs: success rate against samples, SAC vs PPO.

    python -m bgloco.policies.curves docs/training/*.csv --out docs/learning_curve.png

Each CSV is a run's `eval.csv` (train.py: timesteps, success_rate, mean_return,
mean_length, wall_s), named `<algo>_seed<k>.csv` (the algorithm and seed are read from
the name). Runs of one algorithm are drawn thin, their mean (over the seeds that reached
that sample count) thick. The evaluation courses are train.py's: 50 fixed validation
courses (3 obstacles), seeds 900000+, disjoint from eval2d's 12345+.
"""

from __future__ import annotations

import argparse
import csv
import re
from collections import defaultdict
from pathlib import Path

import numpy as np

NAME = re.compile(r"(?P<algo>[a-z]+)_seed(?P<seed>\d+)")
COLORS = {"sac": "tab:blue", "ppo": "tab:orange"}


def read_run(path: str | Path) -> dict:
    """{algo, seed, steps (n,), success (n,), wall_s (n,)} of one eval CSV."""
    path = Path(path)
    m = NAME.search(path.stem)
    if m is None:
        raise ValueError(f"{path}: the name must read <algo>_seed<k>.csv (e.g. sac_seed0.csv)")
    rows = list(csv.DictReader(path.open()))
    if not rows:
        raise ValueError(f"{path}: no evaluation rows")
    missing = {"timesteps", "success_rate", "wall_s"} - set(rows[0])
    if missing:
        raise ValueError(f"{path}: missing columns {sorted(missing)} (is it a train.py eval.csv?)")
    return {"algo": m["algo"], "seed": int(m["seed"]),
            "steps": np.array([float(r["timesteps"]) for r in rows]),
            "success": np.array([float(r["success_rate"]) for r in rows]),
            "wall_s": np.array([float(r["wall_s"]) for r in rows])}


def plot(paths: list[str], out: str, title: str = "BG-policy training: success on 50 validation courses") -> dict:
    """Draw the runs; returns per algorithm the final success of each seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [read_run(p) for p in paths]
    by_algo = defaultdict(list)
    for r in runs:
        by_algo[r["algo"]].append(r)
    fig, ax = plt.subplots(figsize=(7.5, 4.2), dpi=120)
    summary = {}
    for algo, rs in sorted(by_algo.items()):
        color = COLORS.get(algo, None)
        for r in rs:
            ax.plot(r["steps"] / 1e6, 100 * r["success"], color=color, alpha=0.35, lw=1)
        grid = np.unique(np.concatenate([r["steps"] for r in rs]))
        mean = [np.mean([np.interp(s, r["steps"], r["success"]) for r in rs if r["steps"][-1] >= s])
                for s in grid]
        ax.plot(grid / 1e6, 100 * np.array(mean), color=color, lw=2.2,
                label=f"{algo.upper()} ({len(rs)} seed{'s' if len(rs) > 1 else ''})")
        summary[algo] = {f"seed{r['seed']}": {"final_steps": int(r["steps"][-1]),
                                              "final_success": float(r["success"][-1]),
                                              "best_success": float(r["success"].max())} for r in rs}
    ax.set_xlabel("environment samples (millions)")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-2, 102)
    ax.set_xlim(left=0)
    ax.grid(alpha=0.3)
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower right")
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return summary


def main(argv=None) -> int:
    import json

    ap = argparse.ArgumentParser(description="Learning curves (success rate) of training runs")
    ap.add_argument("csv", nargs="+", help="eval CSVs named <algo>_seed<k>.csv")
    ap.add_argument("--out", default="docs/learning_curve.png")
    a = ap.parse_args(argv)
    try:
        print(json.dumps(plot(a.csv, a.out), indent=2))
    except (ValueError, OSError) as exc:
        print(f"curves: {exc}")
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
