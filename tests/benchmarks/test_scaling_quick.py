"""benchmarks/scaling.py --quick: the results file comes from the script, with measured times."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from marl_manip.envs import CooperativeCarryEnv
from marl_manip.trainers.algorithms import build_algorithm
from marl_manip.trainers.checkpoint import load_checkpoint
from marl_manip.trainers.config import merge_config

pytestmark = pytest.mark.xdist_group("tiny_pairwise_run")  # one training for both modules

ROOT = Path(__file__).resolve().parents[2]


def _load_script():
    path = ROOT / "benchmarks" / "scaling.py"
    spec = importlib.util.spec_from_file_location("scaling_benchmark", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("scaling_benchmark", module)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def quick_results(tmp_path_factory):
    out = tmp_path_factory.mktemp("scaling")
    runs = out / "runs"
    scaling = _load_script()
    # One finished "run" of a cell, as marl-manip train leaves it: the script must read it.
    run = runs / "da_rl_n2_s0_e40"
    run.mkdir(parents=True)
    summary = {"episodes": 40, "final_success": 0.5, "wall_clock_s": 3.0, "peak_rss_mb": 9.0}
    (run / "summary.json").write_text(json.dumps(summary))
    (run / "eval.csv").write_text(
        "episode,frames,success_ratio,system_return\n0,0,0.0,-1\n20,2,0.85,-1\n40,4,0.5,-1\n"
    )
    algos = ["da_rl", "da_rl:shared", "gt_rl:full", "gt_rl:pairwise"]
    argv = ["--quick", "--arms", "2", "4", "--algos", *algos]
    path = scaling.main(
        [*argv, "--seeds", "0", "--runs", str(runs), "--out-dir", str(out), "--no-plot"]
    )
    return json.loads(path.read_text())


def test_file_has_the_common_header_and_every_cell(quick_results):
    assert {"name", "command", "date", "machine", "results"} <= set(quick_results)
    assert quick_results["name"] == "scaling" and quick_results["command"].startswith("python ")
    assert quick_results["settings"] == {
        "batch": 16,
        "updates": 3,
        "arms": [2, 4],
        "algos": ["da_rl", "da_rl:shared", "gt_rl:full", "gt_rl:pairwise"],
        "replay": None,
    }
    cells = {(r["algo"], r["n_agents"]) for r in quick_results["results"]}
    algos = ("da_rl", "da_rl:shared", "gt_rl:full", "gt_rl:pairwise")
    assert cells == {(a, n) for a in algos for n in (2, 4)}


def test_learner_times_are_measured_and_ratios_follow_from_them(quick_results):
    rows = {(r["algo"], r["n_agents"]): r for r in quick_results["results"]}
    for n in (2, 4):
        base = rows["da_rl", n]["learner_ms"]
        assert base > 0 and rows["da_rl", n]["learner_ratio_vs_da_rl"] == 1.0
        pair = rows["gt_rl:pairwise", n]
        assert pair["learner_ratio_vs_da_rl"] == pytest.approx(pair["learner_ms"] / base)
        cpu = rows["da_rl", n]["learner_cpu_ms"]
        assert cpu > 0 and pair["learner_cpu_ms"] > 0
        assert pair["learner_cpu_ratio_vs_da_rl"] == pytest.approx(pair["learner_cpu_ms"] / cpu)
        assert "times_ms" not in pair and "cpu_times_ms" not in pair
        assert 0.0 <= pair["nash_converged_frac"] <= 1.0
    assert "refused" in rows["gt_rl:full", 4] and "learner_ms" not in rows["gt_rl:full", 4]
    assert rows["gt_rl:full", 2]["parameters"] > rows["da_rl", 2]["parameters"]
    for n in (2, 4):  # one network per robot (the default) against one for all
        shared = rows["da_rl:shared", n]["parameters"]
        assert n * 0.9 * shared < rows["da_rl", n]["parameters"] < n * shared
    assert "learner_ms_note" not in json.dumps(quick_results)


def test_runs_are_read_from_their_files_and_missing_ones_are_marked(quick_results):
    rows = {(r["algo"], r["n_agents"]): r for r in quick_results["results"]}
    ran = rows["da_rl", 2]
    assert ran["trained"] and ran["episodes"] == 40 and ran["final_success"] == 0.5
    assert ran["episodes_to_80"] == 20 and ran["episodes_to_90"] is None
    assert ran["lowest_after_80"] == 0.5 and ran["lowest_after_90"] is None  # 0.85, then 0.5
    assert ran["best_success"] == 0.85 and ran["peak_rss_mb"] == 9.0
    assert rows["gt_rl:pairwise", 4] | {"trained": False} == rows["gt_rl:pairwise", 4]
    assert "final_success" not in rows["gt_rl:pairwise", 4]


def test_table_prints_every_row_of_the_file(quick_results, tmp_path, capsys):
    path = tmp_path / "scaling.json"
    path.write_text(json.dumps(quick_results))
    _load_script().main(["--table", str(path)])
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ")]
    assert len(lines) == 1 + len(quick_results["results"])
    assert any(
        "| da_rl | 2 | 0 |" in line and "| 40 | 0.50 | 20 / never |" in line for line in lines
    )


def test_summary_has_one_line_per_cell_over_its_seeds(quick_results):
    rows = quick_results["results"]
    lines = _load_script().summary_table(rows).splitlines()[2:]
    assert len(lines) == len({(r["algo"], r["n_agents"]) for r in rows})
    (da_rl_2,) = [line for line in lines if line.startswith("| da_rl | 2 |")]
    assert "| 1 × 40 | 0.50 / 0.50 | 0/1 | 20 / never | 9 |" in da_rl_2
    assert any(line.startswith("| gt_rl:full | 4 | refused |") for line in lines)


def test_grid_has_one_line_per_algo_and_a_column_per_n(quick_results):
    rows = quick_results["results"]
    lines = _load_script().grid_table(rows).splitlines()
    arms = sorted({r["n_agents"] for r in rows})
    assert lines[0] == "| algo | " + " | ".join(f"{n} arms" for n in arms) + " |"
    assert len(lines[2:]) == len({r["algo"] for r in rows})
    (da_rl,) = [line for line in lines if line.startswith("| da_rl |")]
    assert da_rl.startswith("| da_rl | never · 0/1 · 1.0× |"), da_rl
    (full,) = [line for line in lines if line.startswith("| gt_rl:full |")]
    assert "| refused |" in full


def test_summary_median_counts_runs_that_never_reached_as_latest():
    median = _load_script()._median_episodes
    assert median([600, None, 800]) == "800"
    assert median([600, None, None]) == "never"
    assert median([400, 600, 1000]) == "600"


def test_replay_costs_feed_a_runs_transitions_to_its_trained_learner(tiny_pairwise_run, tmp_path):
    scaling = _load_script()
    argv = ["--quick", "--arms", "4", "--algos", "da_rl", "gt_rl:pairwise", "--seeds", "0"]
    argv += ["--replay", str(tiny_pairwise_run), "--runs", str(tmp_path), "--no-plot"]
    path = scaling.main([*argv, "--out-dir", str(tmp_path), "--name", "replayed"])
    rows = {r["algo"]: r for r in json.loads(path.read_text())["results"]}
    assert rows["gt_rl:pairwise"]["from_checkpoint"] and not rows["da_rl"]["from_checkpoint"]
    assert {r["replay_run"] for r in rows.values()} == {str(tiny_pairwise_run)}
    # Built from the run's own config (hidden [32, 32]), not the cell's default network.
    default = scaling.learner_costs(["gt_rl:pairwise"], 4, 16, 1)["gt_rl:pairwise"]
    assert rows["gt_rl:pairwise"]["parameters"] < default["parameters"]
    assert rows["gt_rl:pairwise"]["learner_ms"] > 0 and rows["da_rl"]["learner_ms"] > 0
    # The first update's loss is the checkpoint's learner's on that replayed batch.
    state = load_checkpoint(tiny_pairwise_run / "checkpoint.pt")
    cfg = merge_config(state["config"])
    env = CooperativeCarryEnv(num_envs=1, seed=0, **cfg.carry_kwargs())
    loss = build_algorithm(cfg, env).loss
    env.close()
    loss.load_state_dict(state["loss"])
    expected = float(loss(scaling.replay_batch(state, 16))["loss"])
    assert rows["gt_rl:pairwise"]["first_loss"] == pytest.approx(expected, rel=1e-6)


def test_replay_of_another_arm_count_is_refused(tiny_pairwise_run, tmp_path):
    with pytest.raises(SystemExit):
        _load_script().main(["--arms", "6", "--replay", str(tiny_pairwise_run), "--no-plot"])
