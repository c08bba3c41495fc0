"""The results table of eval summaries (hebbvision.evaluation.table, hebbvision-table)."""

import copy
import json

import pytest

from hebbvision.evaluation.table import basin_extent, level_table, markdown_table, merged_success_rates
from hebbvision.programs.cli import table_main as main


def _levels(rates, values):
    return [
        {"level": v, "success_rate": r, "ci_low": max(0.0, r - 0.2), "ci_high": min(1.0, r + 0.2)}
        for v, r in zip(values, rates, strict=True)
    ]


def _summary(world="forest", seed=0, rot_rates=(1.0, 0.6, 0.0, 0.8)):
    entry = {
        "success_rate": {
            "rotation": _levels(rot_rates, [5.0, 10.0, 20.0, 30.0]),
            "translation": _levels([0.4, 1.0], [0.25, 0.5]),
            "joint": _levels([1.0], [[5.0, 0.25]]),
        },
        "overall_success_rate": 0.5,
        "successes": 4,
        "trials": 8,
        "median_final_rot_err_deg": 0.456,
        "median_final_trans_err_m": 0.109,
        "median_settling_time_s": 3.7,
        "checkpoint": None,
    }
    return {
        "world": {"name": world},
        "controllers": {"pd": entry},
        "config": {
            "eval": {"trials": 8, "controllers": ["pd"]},
            "run": {"seed": seed},
            **{key: {} for key in ("world", "eye", "dynamics")},
        },
    }


def test_basin_is_the_last_level_before_the_first_failure():
    """A far level that succeeds by luck (0.8 at 30 deg after 0 at 20 deg) does not widen the basin."""
    assert basin_extent(_levels([1.0, 0.6, 0.0, 0.8], [5, 10, 20, 30])) == 10
    assert basin_extent(_levels([0.4, 1.0], [0.25, 0.5])) is None
    assert basin_extent(_levels([0.5, 0.5], [1, 2]), threshold=0.5) == 2


def test_table_rows_merge_and_refuse_other_initial_conditions():
    a = _summary()
    b = copy.deepcopy(a)
    b["controllers"] = {"backprop": b["controllers"]["pd"]}
    b["config"]["eval"]["controllers"] = ["checkpoint"]  # another controller list: still the same runs
    table = markdown_table([a, b, a])
    lines = table.splitlines()
    assert len(lines) == 2 + 2  # header, rule, pd once (repeated summary skipped), backprop
    assert "| forest | pd | 0.50 (4/8) | 10° | – | 5 + 0.25 | 0.46° | 10.9 cm | – | – |" in lines
    merged = merged_success_rates([a, b, a])
    assert list(merged) == ["forest"] and list(merged["forest"]) == ["pd", "backprop"]
    with pytest.raises(ValueError, match=r"run\.seed"):
        markdown_table([a, _summary(seed=1)])
    assert len(markdown_table([a, _summary(world="house", seed=1)]).splitlines()) == 4


def test_cli_names_a_file_that_is_not_a_summary(tmp_path, capsys):
    good, bad = tmp_path / "summary.json", tmp_path / "notes.txt"
    good.write_text(json.dumps(_summary()))
    bad.write_text("not json")
    assert main([str(good), "--figures", str(tmp_path / "figs")]) == 0
    assert "| forest | pd |" in capsys.readouterr().out
    assert (tmp_path / "figs" / "forest_region_of_attraction.png").stat().st_size > 0
    assert main([str(good), str(bad)]) == 2
    assert "notes.txt: not a readable summary.json" in capsys.readouterr().err


def test_paired_p_values_span_merged_summaries_and_levels():
    """Two summaries of the same runs (the main job's and a later one): McNemar's exact p of each
    controller against pd uses the per-run successes each summary stores, per level and overall."""
    from scipy.stats import binomtest

    a = _summary()
    a["runs"] = {"level_index": [-1] + [i for i in range(7) for _ in range(2)]}  # example + 7 levels x 2
    a["controllers"]["pd"]["runs"] = {"success": "1" + "11111111000000"}
    a["controllers"]["pd"]["certificate"] = {"max_real_eigenvalue": -0.5, "stable": True}
    b = copy.deepcopy(a)
    b["controllers"] = {"hebbian": copy.deepcopy(a["controllers"]["pd"])}
    b["controllers"]["hebbian"]["runs"] = {"success": "0" + "00000000111111"}
    b["controllers"]["hebbian"]["certificate"] = {"max_real_eigenvalue": 0.2, "stable": False}
    rows = markdown_table([a, b]).splitlines()
    p_all = binomtest(6, 14, 0.5).pvalue  # 8 runs only pd, 6 only hebbian (the example is not counted)
    assert rows[3].split(" | ")[1] == "hebbian" and f"| {p_all:.3f} | UNSTABLE (0.2) |" in rows[3]
    assert "| – | stable (-0.5) |" in rows[2]
    levels = level_table([a, b]).splitlines()
    assert levels[0].endswith("| p: hebbian vs pd |") and len(levels) == 2 + 7
    assert levels[2].endswith(f"| {binomtest(0, 2, 0.5).pvalue:.3f} |")  # rotation 5: both runs only pd
