"""benchmarks/polymatrix_solver.py --quick: the results file comes from the script, every setting
is measured on the same learner games, and the table renders every row."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest
import torch

from marl_manip.envs import CooperativeCarryEnv
from marl_manip.nash.tolerances import POLYMATRIX_BR_ROUNDS
from marl_manip.trainers.algorithms import build_algorithm
from marl_manip.trainers.checkpoint import load_checkpoint
from marl_manip.trainers.config import load_config, merge_config

pytestmark = pytest.mark.xdist_group("tiny_pairwise_run")  # one training for both modules

ROOT = Path(__file__).resolve().parents[2]
KEY = ("backend", "random_starts", "br_rounds", "max_iter")


def _load_script():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    path = ROOT / "benchmarks" / "polymatrix_solver.py"
    spec = importlib.util.spec_from_file_location("polymatrix_solver_benchmark", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("polymatrix_solver")
    path = _load_script().main(["--quick", "--out-dir", str(out)])
    return json.loads(path.read_text())


def test_every_setting_is_measured_with_the_common_header(results):
    script = _load_script()
    assert {"name", "command", "date", "machine", "results"} <= set(results)
    assert results["settings"] == {
        "arms": [4],
        "batch": 32,
        "repeats": 3,
        "torch_threads": 1,
        "runs": None,
        "algos": ["gt_rl:pairwise"],
    }
    rows = results["results"]
    got = [tuple(r[k] for k in KEY) for r in rows]
    assert got == list(script.SETTINGS)
    for r in rows:
        assert r["cpu_ms"] > 0 and r["wall_ms"] > 0 and r["n_agents"] == 4 and r["batch"] == 32
        assert 0.0 <= r["pure_frac"] <= r["converged_frac"] + 1e-12 <= 1.0 + 1e-12
        assert r["gap_mean"] >= 0.0 and r["games"] == "init" and r["algo"] == "gt_rl:pairwise"
        assert r["value_diff_mean"] >= 0.0 and r["value_scale"] > 0.0
    (reference,) = [r for r in rows if tuple(r[k] for k in KEY) == script.REFERENCE]
    assert reference["value_diff_mean"] == 0.0


def test_the_first_settings_are_the_learners_on_both_backends():
    script = _load_script()
    cfg = load_config(["algo=gt_rl"]).algo
    learner = (cfg.polymatrix_random_starts, POLYMATRIX_BR_ROUNDS, cfg.polymatrix_max_iter)
    assert script.SETTINGS[:2] == (("torch", *learner), ("numba", *learner))


def test_the_numba_default_is_compared_with_torch_on_the_same_games(results):
    torch_row, numba_row = results["results"][:2]
    assert "agree_with_torch" not in torch_row
    assert 0.0 <= numba_row["agree_with_torch"] <= 1.0
    if numba_row["agree_with_torch"] == 1.0:  # same profiles: same verified flags
        assert numba_row["pure_frac"] == torch_row["pure_frac"]


def test_table_prints_every_row(results, tmp_path, capsys):
    path = tmp_path / "polymatrix_solver.json"
    path.write_text(json.dumps(results))
    _load_script().main(["--table", str(path)])
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ")]
    assert len(lines) == 1 + len(results["results"])
    learner = "| 4 | init | gt_rl:pairwise | numba | {} | {} | {} |".format(
        *_load_script().SETTINGS[1][1:]
    )
    assert lines[2].startswith(learner) and "| 1.00 |" in lines[2]


def test_trained_games_come_from_the_runs_checkpoint(tiny_pairwise_run):
    """--runs: the games of a finished GT-RL pairwise run's target network on replayed states."""
    run, tmp_path = tiny_pairwise_run, tiny_pairwise_run.parent
    script = _load_script()
    assert script.trained_run(tmp_path, "gt_rl:pairwise", 4) == run
    assert script.trained_run(tmp_path, "gt_rl:pairwise", 6) is None
    assert script.trained_run(tmp_path, "gt_rl:pairwise_dense", 4) is None
    utility, pairwise = script.trained_games(run, 8)
    assert utility.shape == (8, 4, 15) and pairwise.shape == (8, 4, 4, 15, 15)
    assert bool(torch.isfinite(pairwise).all()) and bool((pairwise[:, 1, 1] == 0).all())
    assert int(torch.linalg.matrix_rank(pairwise[0, 0, 1])) == 1  # the run's rank-1 tables
    # The checkpoint's target network, not a freshly initialised one, on the same replayed states.
    state = load_checkpoint(run / "checkpoint.pt")
    env = CooperativeCarryEnv(num_envs=1, seed=0, **merge_config(state["config"]).carry_kwargs())
    torch.manual_seed(123)
    fresh = build_algorithm(merge_config(state["config"]), env).loss
    env.close()
    data = script.replay_batch(state, 8)["next"]
    with torch.no_grad():
        fresh_utility, _ = fresh._payoffs(data, target=True)
        fresh.load_state_dict(state["loss"])
        loaded_utility, _ = fresh._payoffs(data, target=True)
    assert torch.equal(utility, loaded_utility) and not torch.allclose(utility, fresh_utility)
