"""benchmarks/polymatrix_solver.py --quick: the results file comes from the script, every setting
is measured on the same learner games, and the table renders every row."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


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
    assert results["settings"] == {"arms": [4], "batch": 32, "repeats": 3, "torch_threads": 1}
    rows = results["results"]
    got = [(r["backend"], r["random_starts"], r["br_rounds"], r["max_iter"]) for r in rows]
    assert got == list(script.SETTINGS)
    for r in rows:
        assert r["cpu_ms"] > 0 and r["wall_ms"] > 0 and r["n_agents"] == 4 and r["batch"] == 32
        assert 0.0 <= r["pure_frac"] <= r["converged_frac"] + 1e-12 <= 1.0 + 1e-12
        assert r["gap_mean"] >= 0.0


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
    assert "| 4 | numba | 8 | 10 | 100 |" in lines[2] and "| 1.00 |" in lines[2]
