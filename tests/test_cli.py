"""The command line: a user's mistake is one line on stderr and exit status 2; one key=value grammar
for every verb; ``--help`` lists each verb's keys."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from marl_manip.cli import EXIT_USAGE, TRACEBACK_ENV, UsageError, main, parse_key_values, user_error
from marl_manip.trainers.config import ConfigError


@pytest.fixture(autouse=True)
def _no_traceback_env(monkeypatch):
    monkeypatch.delenv(TRACEBACK_ENV, raising=False)


@pytest.mark.parametrize(
    "exc,line",
    [
        (
            ConfigError("config value algo.lr=-1.0 is invalid"),
            "config value algo.lr=-1.0 is invalid",
        ),
        (
            UsageError("unknown option '--x';\n  expected key=value"),
            "unknown option '--x'; expected",
        ),
        (FileNotFoundError("no checkpoint at 'x.pt'"), "no checkpoint at 'x.pt'"),
        (PermissionError(13, "Permission denied", "/root/run"), "Permission denied: '/root/run'"),
        (NotADirectoryError(20, "Not a directory", "f/run"), "Not a directory: 'f/run'"),
        (RuntimeError("a bug"), None),  # not the user's: keeps its traceback
        (KeyError("algo"), None),
        (OSError("connection reset"), None),  # an OSError about no file of the user's
    ],
)
def test_user_errors_are_one_line_and_bugs_are_not_user_errors(exc, line):
    message = user_error(exc)
    if line is None:
        assert message is None
    else:
        assert message.startswith(line) and "\n" not in message, message


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize(
    "argv,expected",
    [
        (
            ["train", "algo.lr=-1"],
            "marl-manip train: error: config value algo.lr=-1.0 is invalid; expected a number > 0",
        ),
        (["train", "algo.lrr=0.1"], "marl-manip train: error: unknown config key 'algo.lrr'"),
        (["train", "algo=ppo"], "marl-manip train: error: unknown option algo=ppo; expected one"),
        (["train", "seed=abc"], "marl-manip train: error: config value seed='abc' is invalid;"),
        (["trian"], "marl-manip trian: error: argument command: invalid choice: 'trian'"),
        (["eval", "--episodes", "5"], "marl-manip eval: error: unknown option '--episodes';"),
        (["eval"], "marl-manip eval: error: config value checkpoint is missing; expected"),
        (["eval", "nowhere/checkpoint.pt"], "marl-manip eval: error: no checkpoint at 'nowhere/"),
        (["eval", "x.pt", "episodez=3"], "marl-manip eval: error: unknown config key 'episodez'"),
        (["render", "x.pt", "out=a.mp4", "a", "b"], "marl-manip render: error: cannot parse"),
        (["demo", "episodes=many"], "marl-manip demo: error: config value episodes='many' is"),
        (["plot"], "marl-manip plot: error: config value runs_dir is missing"),
        (["sweep", "config=nope"], "marl-manip sweep: error: no sweep config 'nope'; available"),
    ],
)
def test_a_mistake_is_one_line_on_stderr_and_exit_2(capsys, argv, expected):
    code, out, err = _run(capsys, *argv)
    assert code == EXIT_USAGE
    assert err.startswith(expected) and err.count("\n") == 1, err
    assert "Traceback" not in err and out == ""


def test_a_bad_sweep_override_fails_before_any_run_starts(capsys, tmp_path):
    code, _, err = _run(
        capsys,
        "sweep",
        "algos=[da_rl]",
        "rewards=[rs1]",
        "seeds=[0]",
        f"runs_dir={tmp_path}",
        "overrides=[algo.lrr=1]",
    )
    assert code == EXIT_USAGE and err.count("\n") == 1, err
    assert err.startswith("marl-manip sweep: error: sweep run da_rl/rs1: unknown config key")
    assert list(tmp_path.iterdir()) == []  # no run directory was made


def test_a_run_directory_that_cannot_be_written_is_one_line(capsys, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    code, _, err = _run(capsys, "train", f"run_dir={blocker / 'run'}", "progress=false")
    assert code == EXIT_USAGE and err.count("\n") == 1, err
    assert err.startswith(
        f"marl-manip train: error: cannot write the run directory run_dir='{blocker / 'run'}'"
    )


def test_an_unreadable_checkpoint_is_one_line(capsys, tmp_path):
    broken = tmp_path / "checkpoint.pt"
    broken.write_bytes(b"PK\x03\x04 truncated")
    code, _, err = _run(capsys, "eval", str(broken))
    assert code == EXIT_USAGE and err.count("\n") == 1, err
    assert err.startswith(f"marl-manip eval: error: checkpoint '{broken}' is corrupt or truncated")


def test_traceback_on_request(monkeypatch):
    with pytest.raises(ConfigError, match="algo.lr"):
        main(["--traceback", "train", "algo.lr=-1"])
    with pytest.raises(ConfigError, match="algo.lr"):
        main(["train", "algo.lr=-1", "--traceback"])
    monkeypatch.setenv(TRACEBACK_ENV, "1")
    with pytest.raises(ConfigError, match="algo.lr"):
        main(["train", "algo.lr=-1"])


def test_the_installed_command_prints_one_line_and_exits_2():
    """The real entry point, in its own process (the only subprocess here: ~4 s of imports)."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    env.pop(TRACEBACK_ENV, None)
    out = subprocess.run(
        [sys.executable, "-m", "marl_manip.cli", "train", "algo.lr=-1"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr == (
        "marl-manip train: error: config value algo.lr=-1.0 is invalid; expected a number > 0\n"
    )


@pytest.mark.parametrize(
    "verb,keys",
    [
        ("train", ["algo=central_dqn|da_rl|gt_rl|qmix|vdn", "algo.lr: float = 0.001", "init_from"]),
        ("eval", ["checkpoint: str (required)", "episodes: int = 100", "env.KEY=VALUE"]),
        ("render", ["checkpoint: str (required)", "out: str (required)", "seed: int = 0"]),
        (
            "sweep",
            ["config: default|paper|paper_dynamic = 'default'", "parallel: int = 1", "extra.algos"],
        ),
        ("plot", ["runs_dir: str (required)", "out_dir: str | None = None"]),
        ("demo", ["episodes: int = 20", "seed: int = 0", "out: str = 'runs/demo'"]),
    ],
)
def test_help_lists_the_keys_of_each_verb(capsys, verb, keys):
    with pytest.raises(SystemExit) as done:
        main([verb, "--help"])
    out = capsys.readouterr().out
    assert done.value.code == 0 and f"usage: marl-manip {verb}" in out
    for key in keys:
        assert key in out, (key, out)


def _target(checkpoint: str | Path, episodes: int = 100, video: str | None = None, overrides=()):
    """A function shaped like evaluate_checkpoint, for the parser."""


def test_key_values_are_typed_by_the_function_signature():
    parsed = parse_key_values(
        _target, ["runs/x.pt", "episodes=7", "env.dynamics=dynamic"], ("env",), positional=True
    )
    assert parsed == {
        "checkpoint": "runs/x.pt",
        "episodes": 7,
        "video": None,
        "overrides": ["env.dynamics=dynamic"],
    }
    assert parse_key_values(_target, ["checkpoint=a", "video=v.mp4"])["video"] == "v.mp4"
    with pytest.raises(UsageError, match="cannot parse argument 'runs/x'; expected key=value"):
        parse_key_values(_target, ["runs/x"])  # not positional
    with pytest.raises(
        ConfigError, match="config value episodes='7.5' is invalid; expected an int"
    ):
        parse_key_values(_target, ["checkpoint=a", "episodes=7.5"])


def test_warnings_our_own_in_one_line_library_deprecations_hidden(capsys):
    from marl_manip.cli import _show_warning
    from marl_manip.trainers.checkpoint import CheckpointFallbackWarning

    _show_warning("checkpoint 'x' is corrupt;\n resuming", CheckpointFallbackWarning, "t.py", 3)
    _show_warning("old API", DeprecationWarning, "lib.py", 1)
    _show_warning("odd input", UserWarning, "lib.py", 7)
    err = capsys.readouterr().err
    assert err.startswith("marl-manip: warning: checkpoint 'x' is corrupt; resuming\n")
    assert "old API" not in err and "lib.py:7: UserWarning: odd input" in err


@pytest.mark.parametrize(
    "pairs,shown",
    [
        ([], ["algo.share_params: bool = False", "algo.pairwise_rank: int | None = None"]),
        (["algo=gt_rl"], ["algo.name: str = 'gt_rl'", "algo.pairwise_rank: int | None = 1"]),
        (["algo=vdn", "seed=3"], ["algo.share_params: bool = True", "runs/vdn_rs1_sawyer2_kin"]),
    ],
)
def test_train_help_shows_the_values_that_run_would_use(capsys, pairs, shown):
    with pytest.raises(SystemExit):
        main(["train", *pairs, "--help"])
    out = capsys.readouterr().out
    for line in shown:
        assert line in out, (line, out)
    assert "a resumed run may change only: episodes, logger.*, progress, torch_threads" in out
