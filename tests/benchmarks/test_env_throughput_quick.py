"""``benchmarks/env_throughput.py --quick`` runs and writes a results file in the shared schema,
with a bare-loop baseline and a ratio beside every env rate (no timing is asserted)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.xdist_group("env_throughput_quick")  # one quick run for all

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
from results_io import read_results  # noqa: E402

ROW_KEYS = {
    "dynamics",
    "num_envs",
    "physics_threads",
    "env_steps_per_s",
    "bare_steps_per_s",
    "ratio",
}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("env_throughput")
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    cmd = [sys.executable, "benchmarks/env_throughput.py", "--quick", "--out-dir", str(out)]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"the quick run failed:\n{proc.stdout}\n{proc.stderr}"
    return read_results(out / "env_throughput.json")


def test_header_names_the_command_and_the_machine(results):
    assert results["name"] == "env_throughput"
    assert "benchmarks/env_throughput.py --quick" in results["command"]
    assert results["machine"]["cores"] >= 1 and results["machine"]["device"] == "cpu"
    assert results["settings"]["quick"] is True and results["settings"]["torch_threads"] == 1
    assert set(results["load_avg"]) == {"before", "after"}


def test_every_row_has_a_rate_a_baseline_and_their_ratio(results):
    rows = results["results"]
    assert {r["dynamics"] for r in rows} == {"kinematic", "dynamic"}
    for r in rows:
        # Dynamic rows also give the env's physics alone (a bare threaded rollout): its ceiling.
        extra = {"rollout_steps_per_s"} if r["dynamics"] == "dynamic" else set()
        assert set(r) == ROW_KEYS | extra, f"row keys {sorted(r)}"
        assert r["env_steps_per_s"] > 0 and r["bare_steps_per_s"] > 0, r
        assert r["ratio"] == pytest.approx(r["env_steps_per_s"] / r["bare_steps_per_s"]), r
        assert not extra or r["rollout_steps_per_s"] > 0, r


def test_dynamic_rows_compare_one_thread_with_several_against_one_baseline(results):
    dynamic = [r for r in results["results"] if r["dynamics"] == "dynamic"]
    threads = sorted(r["physics_threads"] for r in dynamic)
    assert threads[0] == 1 and threads[-1] >= 2, f"physics_threads columns {threads}"
    assert len({r["bare_steps_per_s"] for r in dynamic}) == 1, "one bare mj_step loop per size"
    kinematic = [r for r in results["results"] if r["dynamics"] == "kinematic"]
    assert all(r["physics_threads"] is None for r in kinematic)
