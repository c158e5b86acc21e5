"""`bgloco eval-compare`: is one setting's crossing count better than another's, or noise?

    bgloco eval-compare --base out/gap_base.json --new out/gap_new.json --json out/gap_cmp.json
    bgloco eval-compare --base a0-15.json a16-47.json --new b0-15.json b16-47.json

Each file is a `bgloco eval --json` result. The runs of each side are pooled and paired by seed:
in lockstep a seed is the same course and the same sensor noise on both sides, so a pair differs
only by what changed between the two runs. The counts of pairs where both cross, only the base
crosses, only the new side crosses and neither does are reported, with the seeds of each
discordant group. The test is McNemar's exact test: under "no difference" each discordant pair
is equally likely to go either way, so the two-sided p-value is that of the binomial (n, 1/2)
count of the smaller group among the n discordant pairs (the concordant pairs carry no
information about the difference). Each side's success rate comes with its Wilson 95 % interval.

A p-value over 0.05 says the difference seen is one that chance alone gives often: it is not a
finding, in either direction. Counts of 16 runs near a 50 % rate have a standard deviation of 2.
The two sides must be the same robot, course and planner (the field that differs is named);
seeds on one side only are left out and counted.

What each side ran with is read from the first file of each side (`bgloco eval` records its
commit, "+changes" on a patched tree, and its effective walk config): a differing commit is named,
and so is each walk-config
key whose value differs (`mpc.toe_share [0.0, 1.0] -> [0.1, 0.8]`).

Figures (`--json OUT`): both sides' successes, runs and intervals, the paired table with its
seeds, the p-value, the verdict line, the settings that differ and the machine line.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from bgloco.tools.benchmarks import write_json

MATCH_FIELDS = ("robot", "course", "planner")
"""Fields both sides must share: pairs by seed mean nothing across them."""

RUN_FIELDS = ("speed", "carry_box_kg")
"""Run settings of `bgloco eval` that may differ between the sides: named with the walk config's."""


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial rate (95 % for the default z); (0, 1) for n = 0."""
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= successes <= n:
        raise ValueError(f"successes {successes} must be within 0 .. n = {n}")
    p = successes / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def mcnemar_exact(only_base: int, only_new: int) -> float:
    """Two-sided exact McNemar p-value of the discordant counts: 2 P(X <= min) for X ~ Bin(n, 1/2),
    capped at 1 (1 when there is no discordant pair)."""
    if only_base < 0 or only_new < 0:
        raise ValueError(f"discordant counts must be >= 0, got {only_base}, {only_new}")
    n = only_base + only_new
    if n == 0:
        return 1.0
    k = min(only_base, only_new)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def _load(paths: list[str], side: str) -> tuple[dict, dict[int, dict]]:
    """(the first file's header, {seed: run}) of one side's files, pooled."""
    header: dict | None = None
    runs: dict[int, dict] = {}
    for path in paths:
        try:
            data = json.loads(Path(path).read_text())
        except OSError as exc:
            raise ValueError(f"--{side} {path}: cannot read it ({exc.strerror})") from None
        except json.JSONDecodeError as exc:
            raise ValueError(f"--{side} {path}: not JSON ({exc})") from None
        if not isinstance(data, dict) or data.get("benchmark") != "eval_courses" or not isinstance(
                data.get("runs"), list):
            raise ValueError(f"--{side} {path}: not a `bgloco eval --json` result (no eval_courses "
                             f"'benchmark' with 'runs')")
        if header is None:
            header = data
        for f in MATCH_FIELDS:
            if data.get(f) != header.get(f):
                raise ValueError(f"--{side}: {path} has {f} {data.get(f)!r}, {paths[0]} {header.get(f)!r}: "
                                 f"pool runs of one {f} per side")
        for i, r in enumerate(data["runs"]):
            if r.get("run_error"):
                continue            # a run that did not start has no result: its seed is left out
            try:
                s, ok = int(r["seed"]), r["success"]
            except (KeyError, TypeError, ValueError):
                raise ValueError(f"--{side} {path}: runs[{i}] has no seed and success: {r!r:.80}") from None
            if s in runs and bool(runs[s]["success"]) != bool(ok):
                raise ValueError(f"--{side}: seed {s} is in two files with different results (lockstep "
                                 f"runs repeat: were the files made by different code or settings?)")
            runs[s] = r
    assert header is not None
    return header, runs


def _flat(d: dict, prefix: str = "") -> dict:
    """{"mpc.q_f": 0.1, ...}: a nested config as dotted keys."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_differences(base: dict, new: dict) -> dict:
    """What the two sides ran with, where recorded (`bgloco eval` JSON's machine commit and
    walk_config): the commits and {key: [base value, new value]} for each walk-config key that
    differs (None: the side's JSON does not record its config)."""
    cb, cn = base.get("walk_config"), new.get("walk_config")
    keys = None
    if isinstance(cb, dict) and isinstance(cn, dict):
        fb, fn = _flat(cb), _flat(cn)
        # the operator's side of the runs too (`bgloco eval --speed / --carry-box`)
        fb.update({f"eval.{k}": base.get(k) for k in RUN_FIELDS})
        fn.update({f"eval.{k}": new.get(k) for k in RUN_FIELDS})
        keys = {k: [fb.get(k), fn.get(k)] for k in sorted(set(fb) | set(fn)) if fb.get(k) != fn.get(k)}
    code = [(d.get("machine") or {}).get("commit") or None for d in (base, new)]
    return {"code": code, "walk_config": keys}


def compare(base_paths: list[str], new_paths: list[str], json_out: str | None = None) -> dict:
    """The paired comparison of two sides' eval results (module docstring); writes `json_out`."""
    hb, rb = _load(base_paths, "base")
    hn, rn = _load(new_paths, "new")
    for f in MATCH_FIELDS:
        if hb.get(f) != hn.get(f):
            raise ValueError(f"{f} differs: base {hb.get(f)!r}, new {hn.get(f)!r}; a paired comparison "
                             f"needs the same {f} on both sides")
    for side, runs in (("base", rb), ("new", rn)):
        if not runs:
            raise ValueError(f"--{side}: its files hold no runs")
    seeds = sorted(set(rb) & set(rn))
    if not seeds:
        raise ValueError(f"no seed on both sides (base {min(rb)}..{max(rb)}, new {min(rn)}..{max(rn)}): "
                         f"run both with the same --seed and --courses")
    groups: dict[str, list[int]] = {"both": [], "only_base": [], "only_new": [], "neither": []}
    for s in seeds:
        a, b = bool(rb[s]["success"]), bool(rn[s]["success"])
        groups["both" if a and b else "only_base" if a else "only_new" if b else "neither"].append(s)
    n = len(seeds)
    sides = {}
    for name, runs in (("base", rb), ("new", rn)):
        k = sum(bool(runs[s]["success"]) for s in seeds)
        lo, hi = wilson_interval(k, n)
        sides[name] = {"files": base_paths if name == "base" else new_paths, "successes": k, "runs": n,
                       "success_rate": k / n, "ci95": [lo, hi]}
    p = mcnemar_exact(len(groups["only_base"]), len(groups["only_new"]))
    diff = sides["new"]["successes"] - sides["base"]["successes"]
    if p <= 0.05:
        verdict = f"{'new' if diff > 0 else 'base'} crosses more often (p = {p:.3g} <= 0.05)"
    else:
        verdict = f"no evidence of a difference (p = {p:.3g} > 0.05): chance alone gives {diff:+d} of {n} that often"
    result = {
        "benchmark": "eval_compare", "robot": hb.get("robot"), "course": hb.get("course"),
        "planner": hb.get("planner"), "paired_seeds": n,
        "left_out": {"base_only_seeds": sorted(set(rb) - set(rn)), "new_only_seeds": sorted(set(rn) - set(rb))},
        "base": sides["base"], "new": sides["new"],
        "pairs": {k: {"count": len(v), "seeds": v} for k, v in groups.items()},
        "difference": diff, "p_value": p, "test": "McNemar exact, two-sided", "verdict": verdict,
        "settings": config_differences(hb, hn),
    }
    return write_json(json_out, result)


def format_text(r: dict) -> str:
    """The comparison as a few lines for the terminal."""
    lines = [f"{r['robot']} {r['course']} ({r['planner']}), {r['paired_seeds']} seeds paired"]
    for name in ("base", "new"):
        s = r[name]
        lo, hi = s["ci95"]
        lines.append(f"  {name:4s} {s['successes']:3d} of {s['runs']}  ({100 * s['success_rate']:.0f} %, "
                     f"95 % interval {100 * lo:.0f}-{100 * hi:.0f} %)")
    pr = r["pairs"]
    lines.append(f"  both {pr['both']['count']}, neither {pr['neither']['count']}, "
                 f"only base {pr['only_base']['count']} {pr['only_base']['seeds']}, "
                 f"only new {pr['only_new']['count']} {pr['only_new']['seeds']}")
    lo = r["left_out"]
    if lo["base_only_seeds"] or lo["new_only_seeds"]:
        lines.append(f"  left out (one side only): base {len(lo['base_only_seeds'])}, new {len(lo['new_only_seeds'])}")
    st = r.get("settings") or {}
    code = st.get("code") or [None, None]
    if code[0] != code[1]:
        lines.append(f"  code: base {code[0] or 'not recorded'}, new {code[1] or 'not recorded'}")
    keys = st.get("walk_config")
    if keys is None:
        lines.append("  walk config: not recorded on both sides (older eval JSON)")
    elif keys:
        shown = list(keys.items())[:12]
        lines.append("  walk config differs: " + "; ".join(f"{k} {a!r} -> {b!r}" for k, (a, b) in shown)
                     + (f"; and {len(keys) - len(shown)} more" if len(keys) > len(shown) else ""))
    else:
        lines.append("  walk config: the same on both sides")
    lines.append(f"  {r['verdict']}")
    return "\n".join(lines)


def register(sub) -> None:
    p = sub.add_parser("eval-compare", help="paired comparison of two `bgloco eval` results (McNemar)",
                       description=__doc__.split("\n\n", 1)[1],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--base", nargs="+", required=True, metavar="JSON", help="the baseline's eval JSON file(s)")
    p.add_argument("--new", nargs="+", required=True, metavar="JSON", help="the changed setting's eval JSON file(s)")
    p.add_argument("--json", dest="json_out", metavar="OUT", help="write the figures here")
    p.set_defaults(func=_main)


def _main(args) -> int:
    try:
        r = compare(args.base, args.new, args.json_out)
    except ValueError as exc:
        print(f"bgloco eval-compare: {exc}", file=sys.stderr)
        return 2
    print(format_text(r))
    return 0
