"""Learning-curve plot of training runs (policies/curves.py)."""

from __future__ import annotations

import pytest

from bgloco.policies import curves


def _csv(path, rows):
    path.write_text("timesteps,success_rate,mean_return,mean_length,wall_s\n"
                    + "".join(f"{s},{r},0,0,{i}\n" for i, (s, r) in enumerate(rows)))
    return str(path)


def test_plot_groups_runs_by_algorithm(tmp_path):
    a = _csv(tmp_path / "sac_seed0.csv", [(25000, 0.0), (50000, 0.5), (75000, 0.9)])
    b = _csv(tmp_path / "sac_seed1.csv", [(25000, 0.1), (50000, 0.3)])
    c = _csv(tmp_path / "ppo_seed0.csv", [(25000, 0.0), (50000, 0.2)])
    out = tmp_path / "curve.png"
    s = curves.plot([a, b, c], str(out))
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert s["sac"]["seed0"] == {"final_steps": 75000, "final_success": 0.9, "best_success": 0.9}
    assert s["sac"]["seed1"]["final_success"] == 0.3 and set(s) == {"sac", "ppo"}


def test_bad_csv_names_and_columns_are_explained(tmp_path):
    with pytest.raises(ValueError, match="<algo>_seed<k>"):
        curves.read_run(_csv(tmp_path / "run.csv", [(1, 0.0)]))
    bad = tmp_path / "sac_seed2.csv"
    bad.write_text("steps,rate\n1,0\n")
    with pytest.raises(ValueError, match="missing columns"):
        curves.read_run(bad)
