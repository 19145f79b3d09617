"""The example scripts in ``examples/`` run (default suite) and learn (slow).

Each script's ``train(Args)`` returns the final greedy return per agent, a uniform-random policy's
on the same evaluation envs, and the curve. The smoke runs take one batch with few updates; the
slow runs take each script's default budget at seed 0 and assert the greedy return beats the
random one by the margin stated per script.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
DOCS_FIGURES = EXAMPLES.parent / "docs" / "examples"
SCRIPTS = ("vmas_navigation", "pettingzoo_simple_spread", "carry")
ALGOS = ("da_rl", "gt_rl")
# Required gain (greedy return per agent minus the uniform-random policy's) after each script's
# default budget at seed 0, about half of what was measured (da_rl / gt_rl): VMAS navigation
# 7.48 / 6.95, PettingZoo simple_spread 6.54 / 2.03, carry 3.29 / 3.69.
MARGINS = {"vmas_navigation": 4.0, "pettingzoo_simple_spread": 1.0, "carry": 1.5}


def _load(name: str):
    if str(EXAMPLES) not in sys.path:  # as when run as a script: examples/common.py is importable
        sys.path.insert(0, str(EXAMPLES))
    spec = importlib.util.spec_from_file_location(f"examples_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("name", SCRIPTS)
def test_example_runs_one_small_batch(name, algo, tmp_path, monkeypatch):
    """... and writes its figure under ``runs/`` in the current directory, not into the
    repository's ``docs/examples/`` (the README's images)."""
    readme_figures = {p: p.stat().st_mtime_ns for p in DOCS_FIGURES.glob("*.png")}
    monkeypatch.chdir(tmp_path)
    script = _load(name)
    args = script.parse_args(
        [
            f"--algo={algo}",
            "--num_envs=2",
            "--frames_per_batch=20",
            "--frames=40",
            "--updates_per_batch=2",
            "--batch_size=16",
            "--eval_every=1",
            "--eval_envs=2",
        ]
    )
    result = script.train(args)
    assert [frames for frames, _ in result["curve"]] == [0, 20, 40], result["curve"]
    values = [r for _, r in result["curve"]] + [result["random_return"]]
    assert all(math.isfinite(v) for v in values), f"{name} {algo}: non-finite return {values}"
    assert (tmp_path / "runs" / "examples" / f"{name}_{algo}.png").stat().st_size > 0
    assert {p: p.stat().st_mtime_ns for p in DOCS_FIGURES.glob("*.png")} == readme_figures


def test_example_arguments_parse_into_args():
    script = _load("vmas_navigation")
    args = script.parse_args(["--algo=da_rl", "--lr=0.01", "--no-plot", "--seed=3"])
    assert dataclasses.replace(script.Args(), algo="da_rl", lr=0.01, plot=False, seed=3) == args
    with pytest.raises(ValueError, match="--algo must be 'da_rl' or 'gt_rl', got 'dqn'"):
        script.train(dataclasses.replace(script.Args(), algo="dqn", plot=False))


@pytest.mark.parametrize("name", SCRIPTS)
def test_every_flag_has_help_and_shows_its_default(name, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "1000")  # no wrapped help texts
    script = _load(name)
    with pytest.raises(SystemExit) as exit_info:
        script.parse_args(["--help"])
    assert exit_info.value.code == 0
    options = capsys.readouterr().out.split("options:")[1]
    # One entry per flag: "--name METAVAR  help (default: value)", help maybe on the next line.
    entries = [" ".join(entry.split()) for entry in re.split(r"\n  (?=-)", options)]
    for field in dataclasses.fields(script.Args):
        default = getattr(script.Args(), field.name)
        if field.type == "bool":
            invocation = f"--{field.name}, --no-{field.name}"
        elif field.name == "algo":
            invocation = "--algo {da_rl,gt_rl}"
        else:
            invocation = f"--{field.name} {field.name.upper()}"
        (entry,) = [e for e in entries if e.startswith(invocation + " ")]
        described = entry.removeprefix(invocation).split("(default:")[0]
        assert entry.endswith(f"(default: {default})") and len(described.split()) >= 2, entry


@pytest.mark.parametrize("name", SCRIPTS)
def test_an_unknown_algo_is_a_usage_error(name, capsys):
    script = _load(name)
    with pytest.raises(SystemExit) as exit_info:
        script.parse_args(["--algo", "gtrl"])
    assert exit_info.value.code == 2
    assert "argument --algo: invalid choice: 'gtrl' (choose from 'da_rl', 'gt_rl')" in (
        capsys.readouterr().err
    )


def test_example_runs_as_a_script_from_any_directory(tmp_path):
    """``python examples/carry.py`` finds ``examples/common.py`` beside it, whatever the cwd."""
    run = subprocess.run(
        [sys.executable, str(EXAMPLES / "carry.py"), "--help"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    assert "--algo {da_rl,gt_rl}" in run.stdout and "--no-plot" in run.stdout, run.stdout


def test_gt_rl_with_default_modules_learns_where_only_the_index_tells_agents_apart():
    """Agent identity: VMAS navigation with every goal in every observation.

    The script builds ``JointActionQNet``, ``EquilibriumPolicy`` and ``NashQLoss`` at their defaults
    (width 64 aside). At seed 0 and 4,800 frames (one evaluation, at the end) the greedy return
    beats the random policy's by 5.98; with the code before agent identity (a shared network
    without the index) by 4.50.
    """
    script = _load("vmas_navigation")
    args = ["--algo=gt_rl", "--frames=4800", "--eval_every=100", "--no-plot"]
    result = script.train(script.parse_args(args))
    gain = result["greedy_return"] - result["random_return"]
    assert gain > 5.25, (
        f"GT-RL beat the random policy by {gain:.3f} (greedy {result['greedy_return']:.3f}), "
        "not by 5.25: does the shared joint-action Q still know which agent it computes for?"
    )


@pytest.mark.slow
@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("name", sorted(MARGINS))
def test_example_beats_a_random_policy(name, algo, tmp_path):
    script = _load(name)
    result = script.train(script.parse_args([f"--algo={algo}", f"--out_dir={tmp_path}"]))
    gain = result["greedy_return"] - result["random_return"]
    assert gain > MARGINS[name], (
        f"{name} {algo}: greedy return {result['greedy_return']:.3f} beats the random policy's "
        f"{result['random_return']:.3f} by {gain:.3f}, not by the required {MARGINS[name]}"
    )
