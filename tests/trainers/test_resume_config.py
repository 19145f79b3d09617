"""Resume is the saved run: ``resume=true`` takes the run's config.json, the command line may change
only the resumable keys, and a config that disagrees with the checkpoint is refused before anything
in the run directory is written. The progress bar and the summary line say what was measured."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import shutil
from pathlib import Path

import pytest

from marl_manip.cli import EXIT_USAGE, main
from marl_manip.trainers.checkpoint import load_checkpoint
from marl_manip.trainers.config import AlgoConfig, ConfigError, load_config
from marl_manip.trainers.resume import load_train_config
from marl_manip.trainers.run_logger import read_csv
from marl_manip.trainers.train import train

from .conftest import TINY

pytestmark = pytest.mark.xdist_group("resume_config")  # one finished run for all

EPISODES = ["episodes=10", "progress=true"]  # 4 envs finish 12 episodes by the batch that ends it


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> tuple[Path, str, str]:
    """A tiny DA-RL run trained by the command line: its directory, stdout and stderr."""
    run = tmp_path_factory.mktemp("finished") / "run"
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        assert main(["train", *TINY, *EPISODES, f"run_dir={run}"]) == 0
    return run, out.getvalue(), err.getvalue()


@pytest.fixture
def run(finished, tmp_path) -> Path:
    """A copy of the finished run to resume."""
    return Path(shutil.copytree(finished[0], tmp_path / "run"))


def _untouched(run: Path) -> dict[str, bytes]:
    return {name: (run / name).read_bytes() for name in ("config.json", "checkpoint.pt")}


def test_resume_takes_the_run_config_json(run):
    cfg = load_train_config([f"run_dir={run}", "resume=true"])
    saved = json.loads((run / "config.json").read_text())
    # run_dir is where the run is now (this copy), not where it was saved
    assert dataclasses.asdict(cfg) == {**saved, "resume": True, "run_dir": str(run)}
    assert (cfg.env.name, cfg.episodes, cfg.algo.hidden) == ("planar2", 10, [32, 32])


def test_resume_may_extend_the_budget_and_change_the_logging(run):
    cfg = load_train_config(
        [f"run_dir={run}", "resume=true", "episodes=40", "logger=tensorboard", "progress=false"]
    )
    assert (cfg.episodes, cfg.logger.backends, cfg.progress) == (40, ["tensorboard", "csv"], False)
    assert cfg.logger.video is True  # logger=tensorboard is the option, as for a new run
    assert (cfg.env.num_envs, cfg.eval_every_episodes) == (4, 6)  # the rest as saved


def test_restating_the_saved_config_resumes(run):
    # what a sweep does: the run's own overrides again, with resume=true
    cfg = load_train_config([*TINY, *EPISODES, "algo=da_rl", f"run_dir={run}", "resume=true"])
    assert cfg.resume and cfg.env.name == "planar2"


@pytest.mark.parametrize(
    "override,changed",
    [
        ("algo=gt_rl", "algo=gt_rl would change algo.name from 'da_rl' to 'gt_rl'"),
        ("algo.lr=0.01", "algo.lr=0.01 would change algo.lr from 0.001 to 0.01"),
        ("seed=3", "seed=3 would change seed from 0 to 3"),
        ("env=sawyer2_kinematic", "would change env.name from 'planar2' to 'sawyer2_kinematic'"),
    ],
)
def test_an_override_that_changes_the_run_is_refused_in_one_line(run, capsys, override, changed):
    before = _untouched(run)
    assert main(["train", f"run_dir={run}", "resume=true", override]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and changed in err, err
    assert "may change only episodes, logger.*, progress, torch_threads" in err
    assert _untouched(run) == before


def test_a_config_that_disagrees_with_the_checkpoint_is_refused_before_writing(run, capsys):
    # config.json rewritten for GT-RL beside a DA-RL checkpoint
    saved = json.loads((run / "config.json").read_text())
    saved["algo"] = dataclasses.asdict(AlgoConfig.of("gt_rl"))
    (run / "config.json").write_text(json.dumps(saved))
    before = _untouched(run)
    assert main(["train", f"run_dir={run}", "resume=true"]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert "with algo.name='gt_rl': its checkpoint was trained with algo.name='da_rl'" in err
    # the Python API: the same check, whatever config is passed
    with pytest.raises(ConfigError, match="its checkpoint was trained with algo.name='da_rl'"):
        train(load_config([*TINY, "algo=gt_rl", f"run_dir={run}", "resume=true"]))
    assert _untouched(run) == before


def test_an_extended_run_trains_on_and_saves_its_new_budget(run, capsys):
    assert main(["train", f"run_dir={run}", "resume=true", "episodes=16"]) == 0
    saved = json.loads((run / "config.json").read_text())
    assert (saved["episodes"], saved["env"]["name"]) == (16, "planar2")
    assert read_csv(run / "episodes.csv")[-1]["episode"] >= 16


def test_summary_says_the_budget_was_rounded_up(finished):
    run, out, _ = finished
    episodes = json.loads((run / "summary.json").read_text())["episodes"]
    assert episodes > 10
    assert (
        f"{episodes} episodes (episodes=10 rounded up to whole collector batches of 40 frames)"
        in out
    ), out


def _bar_lines(err: str) -> list[str]:
    return [line for line in err.replace("\r", "\n").splitlines() if "ep/s" in line]


def test_bar_shows_what_was_measured_and_nothing_before(finished):
    first_eval = read_csv(finished[0] / "eval.csv")[0]
    lines = _bar_lines(finished[2])
    assert lines, finished[2]
    # before the first batch: the evaluation at episode 0, no training success rate yet
    assert f"eval={first_eval['success_ratio']:.2f} (ep 0)" in lines[0], lines[0]
    assert "success=" not in lines[0], lines[0]
    assert "nan" not in finished[2]


def test_bar_shows_the_last_evaluation_after_a_resume(run, capsys):
    # eval.csv as a run stopped between two evaluations leaves it, the last one before the stop
    episodes = load_checkpoint(run / "checkpoint.pt")["counters"]["episodes"]
    lines = (run / "eval.csv").read_text().splitlines(keepends=True)
    rows = read_csv(run / "eval.csv")
    kept = [line for line, row in zip(lines[1:], rows, strict=True) if row["episode"] < episodes]
    (run / "eval.csv").write_text(lines[0] + "".join(kept))
    last = read_csv(run / "eval.csv")[-1]
    assert 0 < last["episode"] < episodes
    capsys.readouterr()
    # at its budget already: the bar opens, and the run ends with its final evaluation
    summary = train(load_train_config([f"run_dir={run}", "resume=true"]))
    err = capsys.readouterr().err
    shown = f"eval={last['success_ratio']:.2f} (ep {int(last['episode'])})"
    assert shown in _bar_lines(err)[0], err
    assert "nan" not in err and summary["final_success"] is not None
