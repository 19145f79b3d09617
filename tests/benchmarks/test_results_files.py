"""The benchmark scripts write the results files BENCHMARKS.md reads.

Each script (nash_throughput, learner_step, learner_update, ablation, paper_reproduction, run_all)
runs in its ``--quick`` mode into a temporary folder; the file it writes must carry the shared
header (command as run, date, detected machine) and the fields its ``render`` (the table in
BENCHMARKS.md) reads.
The committed results files must render to the tables BENCHMARKS.md shows. No timing is asserted.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from marl_manip.trainers.config import load_config
from marl_manip.trainers.train import train

from ..trainers.conftest import TINY

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
from results_io import RESULTS_DIR, read_results  # noqa: E402


def _run(script: str, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    cmd = [sys.executable, f"benchmarks/{script}", *args]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{script} {args} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc


def _check_header(payload: dict, name: str, script: str) -> None:
    assert payload["name"] == name
    assert f"benchmarks/{script}" in payload["command"] and "--quick" in payload["command"]
    machine = payload["machine"]
    assert machine["cores"] >= 1 and machine["cpu"] and machine["torch"].startswith("2.")
    assert payload["date"].endswith("+00:00")  # UTC


def test_nash_throughput_quick(tmp_path):
    proc = _run("nash_throughput.py", "--quick", "--out-dir", str(tmp_path))
    payload = read_results(tmp_path / "nash_throughput.json")
    _check_header(payload, "nash_throughput", "nash_throughput.py")
    rows = payload["results"]["rows"]
    assert {(r["kind"], r["actions"], r["batch"]) for r in rows} == {
        (k, a, b)
        for k in ("uniform", "near_team", "near_team_f32")
        for a in (5, 15)
        for b in (1, 256)
    }
    for r in rows:
        assert r["verified"] == 1.0 and r["qe_verified"] == 1.0, r
        assert r["ours_best"] > 0 and r["ratio_prebuilt"] == r["ours_best"] / r["qe_prebuilt"]
    assert {r["kind"] for r in payload["results"]["nashpy"]} == {"uniform", "near_team"}
    table = importlib.import_module("nash_throughput").render(payload)
    assert table in proc.stdout, "the printed table is not the one rendered from the file"


def test_learner_step_quick(tmp_path):
    proc = _run("learner_step.py", "--quick", "--updates", "4", "--out-dir", str(tmp_path))
    payload = read_results(tmp_path / "learner_step.json")
    _check_header(payload, "learner_step", "learner_step.py")
    rows = {r["method"]: r for r in payload["results"]["rows"]}
    assert set(rows) == {"IndependentQLoss", "NashQLoss"}
    assert rows["IndependentQLoss"]["ratio_median"] == 1.0
    assert (
        0 <= rows["NashQLoss"]["operator_share"] <= 1 and 0 <= rows["NashQLoss"]["pure_frac"] <= 1
    )
    assert payload["settings"]["updates"] == 4 and payload["settings"]["params"] == "shared"
    assert importlib.import_module("learner_step").render(payload) in proc.stdout


@pytest.mark.slow
def test_learner_update_quick(tmp_path):
    args = ("--quick", "--updates", "2", "--warmup", "1", "--cells", "da_rl_n2")
    proc = _run("learner_update.py", *args, "--out-dir", str(tmp_path))
    payload = read_results(tmp_path / "learner_update.json")
    _check_header(payload, "learner_update", "learner_update.py")
    (row,) = payload["results"]["rows"]
    assert row["cell"] == "da_rl_n2" and row["n_agents"] == 2
    assert row["first_loss_new"] == pytest.approx(row["first_loss_previous"], rel=1e-5), (
        "the new and the previous path compute different losses"
    )
    assert (
        row["gflop"] > 0
        and row["limit_ms"] > 0
        and set(row["phases_cpu_ms"]["new"])
        == {
            "sample",
            "loss",
            "backward",
            "clip",
            "adam",
            "target_update",
        }
    )
    assert importlib.import_module("learner_update").render(payload) in proc.stdout


@pytest.mark.slow
def test_physics_threads_quick(tmp_path):
    proc = _run("physics_threads.py", "--quick", "--out-dir", str(tmp_path))
    payload = read_results(tmp_path / "physics_threads.json")
    _check_header(payload, "physics_threads", "physics_threads.py")
    rows = {r["row"]: r for r in payload["results"]["rows"]}
    assert set(rows) == {"default", "default_caller_threads", "one"}
    assert rows["one"]["torch_threads"] == 1, "the torch-at-1-thread row ran at another count"
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    default = subprocess.run(
        [sys.executable, "-c", "import torch; print(torch.get_num_threads())"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    assert rows["default"]["torch_threads"] == int(default.stdout), (
        "the default row did not run at torch's default thread count"
    )
    for name, r in rows.items():
        assert r["ratio"] > 0 and r["cpu_ratio"] > 0 and r["replay_steps_per_s"] > 0, name
    assert importlib.import_module("physics_threads").render(payload) in proc.stdout


@pytest.fixture(scope="module")
def finished_runs(tmp_path_factory) -> Path:
    """Two finished tiny DA-RL runs (seeds 0 and 1), named as the paper sweeps name theirs."""
    runs = tmp_path_factory.mktemp("runs")
    for seed in (0, 1):
        train(load_config([*TINY, f"seed={seed}", f"run_dir={runs / f'da_rl_rs1_s{seed}'}"]))
    return runs


@pytest.mark.xdist_group("paper_runs")
@pytest.mark.parametrize(
    "sweep, name", [("paper", "paper_reproduction"), ("paper_dynamic", "paper_dynamic")]
)
def test_paper_reproduction_collects_finished_runs(sweep, name, finished_runs, tmp_path):
    args = ("--quick", "--sweep", sweep, "--runs", str(finished_runs), "--out-dir", str(tmp_path))
    proc = _run("paper_reproduction.py", *args)
    payload = read_results(tmp_path / f"{name}.json")
    _check_header(payload, name, "paper_reproduction.py")
    assert payload["settings"]["sweep_command"] == f"marl-manip sweep config={sweep}"
    entries = payload["results"]["runs"]
    assert [(e["algo"], e["reward"], e["seed"]) for e in entries] == [
        ("da_rl", "rs1", 0),
        ("da_rl", "rs1", 1),
    ]
    assert all(e["episodes"] >= 12 and 0 <= e["final_success"] <= 1 for e in entries)
    assert all(
        e["episodes_to_90"] is None or e["episodes_to_90"] >= (e["episodes_to_80"] or 0)
        for e in entries
    )
    assert "da_rl/rs1" in payload["results"]["curves"]
    script = importlib.import_module("paper_reproduction")
    assert script.render(payload) in proc.stdout
    assert script.render_runs(payload) in proc.stdout
    # Tiny runs end long before episode 4,000: no settled-success fields.
    assert all(e["from_4000_mean"] is None and e["from_4000_min"] is None for e in entries)


def test_paper_reproduction_stability_of_an_evaluation_curve():
    stability = importlib.import_module("paper_reproduction").stability
    evals = [
        {"episode": float(ep), "success_ratio": s}
        for ep, s in [(0, 0.0), (1000, 0.5), (2000, 0.85), (3000, 0.4), (4000, 1.0), (5000, 0.75)]
    ]
    assert stability(evals) == {
        "lowest_after_80": 0.4,  # the dip after first reaching 0.8 at 2,000, not the 0.0 before it
        "from_4000_mean": 0.875,
        "from_4000_min": 0.75,
    }
    never = [{"episode": 0.0, "success_ratio": 0.1}, {"episode": 500.0, "success_ratio": 0.7}]
    assert stability(never) == {
        "lowest_after_80": None,
        "from_4000_mean": None,
        "from_4000_min": None,
    }


@pytest.mark.slow
def test_ablation_quick(tmp_path):
    proc = _run("ablation.py", "--quick", "--out-dir", str(tmp_path), "--runs", str(tmp_path / "r"))
    payload = read_results(tmp_path / "ablation.json")
    _check_header(payload, "ablation", "ablation.py")
    runs = payload["results"]["runs"]
    assert len(runs) == 2 and not [r for r in runs if "error" in r], runs
    assert set(payload["settings"]["variants"]) == {r["variant"] for r in runs}
    assert importlib.import_module("ablation").render(payload) in proc.stdout


@pytest.mark.slow
def test_run_all_forwards_flags_and_checks_the_file(tmp_path):
    _run("run_all.py", "--quick", "--out-dir", str(tmp_path), "--only", "learner_step.py")
    _check_header(read_results(tmp_path / "learner_step.json"), "learner_step", "learner_step.py")


@pytest.mark.parametrize(
    "name, script",
    [
        ("nash_throughput", "nash_throughput"),
        ("nash_throughput_2threads", "nash_throughput"),
        ("learner_step", "learner_step"),
        ("learner_step_independent", "learner_step"),
        ("learner_update", "learner_update"),
        ("train_speed", "train_speed"),
        ("dynamic_diagnosis", "dynamic_diagnosis"),
        ("dynamic_learning", "dynamic_learning"),
        ("dynamic_transfer", "dynamic_transfer"),
        ("paper_dynamic", "paper_reproduction"),
        ("fault_recovery", "fault_recovery"),
        ("stability", "stability"),
        ("collapse_diagnosis", "collapse_diagnosis"),
        ("physics_threads", "physics_threads"),
    ],
)
def test_committed_results_are_the_tables_in_benchmarks_md(name, script):
    payload = read_results(RESULTS_DIR / f"{name}.json")
    assert payload["name"] == name and f"benchmarks/{script}.py" in payload["command"]
    table = importlib.import_module(script).render(payload)
    rows = [line for line in table.splitlines() if line.startswith("| ") and "---" not in line]
    text = (ROOT / "BENCHMARKS.md").read_text()
    missing = [row for row in rows if row not in text]
    assert not missing, f"BENCHMARKS.md lacks rows of {name}.json: {missing[:3]}"
    assert payload["command"] in text, f"BENCHMARKS.md does not print {name}'s command"


def test_dynamic_diagnosis_measures_the_servo_lag(tmp_path):
    proc = _run("dynamic_diagnosis.py", "--num-envs", "4", "--out-dir", str(tmp_path))
    payload = read_results(tmp_path / "dynamic_diagnosis.json")
    assert payload["name"] == "dynamic_diagnosis" and "dynamic_diagnosis.py" in payload["command"]
    res = payload["results"]
    joints = res["tracking"]["joints"]
    assert [r["joint"] for r in joints] == list(range(7))
    # Servo lag: no joint completes its first commanded move, every one moves the right way.
    assert all(0 < r["per_step"][0] < 0.5 and r["lag_moves"] > 0.5 for r in joints), joints
    assert res["markov"]["r2_servo_state"] > res["markov"]["r2_paper_state"] + 0.3, res["markov"]
    # Twice the control period for the same move: every joint gets further in its first step.
    slow = res["tracking_slow"]["joints"]
    assert all(s["per_step"][0] > r["per_step"][0] for s, r in zip(slow, joints, strict=True))
    oracle = res["episodes"]["kinematic/oracle"]
    assert oracle["success"] == oracle["episodes"] == 4
    assert importlib.import_module("dynamic_diagnosis").render(payload) in proc.stdout


@pytest.mark.slow
@pytest.mark.parametrize("script", ["dynamic_learning", "dynamic_transfer"])
def test_dynamic_learning_scripts_quick(script, tmp_path):
    args = ("--quick", "--out-dir", str(tmp_path), "--runs", str(tmp_path / "r"))
    proc = _run(f"{script}.py", *args)
    payload = read_results(tmp_path / f"{script}.json")
    _check_header(payload, script, f"{script}.py")
    assert importlib.import_module(script).render(payload) in proc.stdout
