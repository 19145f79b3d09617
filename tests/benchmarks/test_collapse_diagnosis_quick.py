"""benchmarks/collapse_diagnosis.py: the probe replays the trainer's evaluations, measures churn,
puts robots' networks back, and renders its tables from the results file."""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import pytest
import torch

from marl_manip.trainers.run_logger import read_csv
from marl_manip.trainers.train import train

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
collapse = importlib.import_module("collapse_diagnosis")


def test_discounted_returns_stop_at_the_episode_end():
    reward = torch.tensor([[[-1.0]], [[-1.0]], [[-5.0]]])  # [T=3, B=1, N=1]
    live = torch.tensor([[True], [True], [False]])
    returns = collapse.discounted_returns(reward, live, 0.5)
    assert returns[:, 0, 0].tolist() == [-1.5, -1.0, 0.0]


def test_churn_counts_changed_greedy_actions_per_robot_and_near_the_goal():
    before = torch.tensor([[0, 1], [2, 3], [4, 5], [6, 0]])
    after = torch.tensor([[0, 1], [2, 4], [1, 5], [6, 0]])
    near = torch.tensor([False, True, True, True])
    churn = collapse._churn(before, after, near)
    assert churn == {
        "churn": 0.5,
        "churn_near_goal": pytest.approx(2 / 3),
        "churn_robots": [0.25, 0.25],
    }


@pytest.mark.slow  # two tiny trainings and the probe set: ~18 s of CPU on a 2-core EPYC
def test_quick_run_replays_the_trainer_and_writes_its_tables(tmp_path, capsys):
    collapse.main(["--quick", "--runs", str(tmp_path / "runs"), "--out-dir", str(tmp_path)])
    payload = json.loads((tmp_path / "collapse_diagnosis.json").read_text())
    assert payload["name"] == "collapse_diagnosis" and payload["cell"]["episodes"] == 8
    (run,) = payload["results"].values()
    evals = run["evals"]
    assert [e["episode"] for e in evals][-1] >= 8 and len(evals) >= 2
    for e in evals:  # the same episodes as the trainer's evaluation: the same success ratio
        assert e["success"] == e["trainer_success"], (e["episode"], e["success"])
        assert e["system_return"] == pytest.approx(e["trainer_system_return"], rel=1e-5), e
        assert e["replay"]["size"] == e["frames"]
    churned = [b for b in run["batches"] if "churn" in b]
    assert len(churned) == len(run["batches"]) - 1
    assert all(0 <= b["churn"] <= 1 and len(b["churn_robots"]) == 2 for b in churned)
    # reach 0 in the quick cell: every later evaluation below the hold floor is a collapse
    swaps = [e["swap"] for e in evals[1:] if e["success"] < payload["cell"]["hold"]]
    assert swaps and all(len(s["restored_robot"]) == 2 for s in swaps)
    table = capsys.readouterr().out
    assert table == collapse.render(payload) + "\n" and "| collapse |" in table
    assert "| da_rl s2 | 4 |" in collapse.render_evals(payload)  # every evaluation, by episode
    # the probe only reads the learner: the same run without it logs the same episodes
    probed = tmp_path / "runs" / "planar2" / "da_rl" / "s2"
    cell = collapse.quick_cell(collapse.CELLS["planar2"])
    train(collapse.run_config(cell, "da_rl", 2, tmp_path / "plain", None))
    for name in ("episodes.csv", "eval.csv"):
        assert read_csv(tmp_path / "plain" / name) == read_csv(probed / name), name
