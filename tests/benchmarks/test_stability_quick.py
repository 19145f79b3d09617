"""benchmarks/stability.py: reach, hold and end per run, IQM with bootstrap intervals, the table."""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import pytest
from scipy.stats import trim_mean

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
stability = importlib.import_module("stability")


def test_iqm_interval_is_the_plotting_one_as_floats():
    values = [0.0, 0.6, 0.9, 0.95, 1.0, 1.0, 1.0, 1.0, 0.2, 0.97]
    estimate, low, high = stability.iqm_ci(values)
    assert low <= estimate <= high and low < high
    assert all(type(x) is float for x in (estimate, low, high))
    assert stability.iqm_ci(values) == (estimate, low, high)


def _finished_run(path: Path, curve: list[tuple[int, float]]) -> Path:
    path.mkdir(parents=True)
    rows = "".join(f"{episode},0,{ratio},-1\n" for episode, ratio in curve)
    (path / "eval.csv").write_text("episode,frames,success_ratio,system_return\n" + rows)
    (path / "summary.json").write_text(json.dumps({"wall_clock_s": 12.34}))
    return path


def test_a_run_that_dips_after_reaching_does_not_hold(tmp_path):
    cell = stability.Cell(("env=planar2",), 300)
    curve = [(0, 0.0), (100, 0.95), (200, 0.5), (300, 1.0)]
    record = stability.run_record(cell, _finished_run(tmp_path / "dips", curve))
    assert (record["first_reach"], record["lowest_after"], record["last"]) == (100, 0.5, 1.0)
    assert not record["holds"] and record["wall_clock_s"] == 12.3
    steady = [(0, 0.0), (100, 0.5), (200, 0.92), (300, 0.85)]
    record = stability.run_record(cell, _finished_run(tmp_path / "holds", steady))
    assert (record["first_reach"], record["lowest_after"], record["holds"]) == (200, 0.85, True)


def test_summary_counts_a_run_that_never_reaches_at_the_budget():
    cell = stability.Cell(("env=planar2",), 300)
    runs = [
        {"first_reach": 100, "lowest_after": 0.9, "last": 1.0, "holds": True, "wall_clock_s": 1},
        {"first_reach": 200, "lowest_after": 0.1, "last": 0.95, "holds": False, "wall_clock_s": 3},
        {"first_reach": None, "lowest_after": None, "last": 0.4, "holds": False, "wall_clock_s": 2},
        {"error": 1, "message": ["boom"]},
    ]
    summary = stability.summarize(cell, runs)
    assert (summary["runs"], summary["reached"], summary["holds"], summary["end_at_reach"]) == (
        3,
        2,
        1,
        2,
    )
    assert summary["median_first_reach"] == 200  # 100, 200 and the budget, 300
    assert summary["iqm_lowest_after"][0] == pytest.approx(trim_mean([0.9, 0.1, 0.0], 0.25))


def test_quick_run_writes_the_results_file_and_its_table(tmp_path, capsys):
    stability.main(
        ["--quick", "--variants", "da_rl", "--runs", str(tmp_path / "runs")]
        + ["--out-dir", str(tmp_path)]
    )
    payload = json.loads((tmp_path / "stability.json").read_text())
    assert payload["name"] == "stability" and payload["cells"]["planar2"]["episodes"] == 8
    (record,) = payload["results"]["planar2"]["da_rl"]["runs"].values()
    assert "error" not in record, record
    assert record["curve"][0][0] == 0 and record["curve"][-1][0] >= 8
    table = capsys.readouterr().out
    assert table == stability.render(payload) + "\n" and "| planar2 | da_rl | 8 | 1 |" in table


def test_the_per_seed_table_lists_each_seeds_first_lowest_and_last():
    runs = {
        "0": {"first_reach": 100, "lowest_after": 0.9, "last": 1.0, "holds": True},
        "1": {"first_reach": None, "lowest_after": None, "last": 0.4, "holds": False},
        "2": {"error": 1, "message": ["boom"]},
    }
    cell = stability.Cell(("env=planar2",), 300)
    for r in runs.values():
        r.setdefault("wall_clock_s", 1)
    block = {"runs": runs, "summary": stability.summarize(cell, list(runs.values()))}
    cells = {"planar2": {"episodes": 300, "reach": 0.9, "hold": 0.8}}
    table = stability.render({"results": {"planar2": {"da_rl": block}}, "cells": cells})
    assert "| planar2 | da_rl | 0, 1 | 100, never | 0.90, - | 1.00, 0.40 |" in table
