"""benchmarks/train_speed.py: phase shares, the median time to reach, a quick run and its table."""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
train_speed = importlib.import_module("train_speed")


def test_speed_record_puts_what_train_did_not_time_outside_and_shares_sum_to_one():
    summary = {
        "episodes": 10,
        "frames": 400,
        "updates": 20,
        "timing": {"start_up": 1.0, "collection": 2.0, "learner": 4.0, "shut_down": 0.5},
    }
    record = train_speed.speed_record(summary, {"process_s": 10.0, "first_episode_s": 4.0})
    assert record["seconds"]["outside_train"] == pytest.approx(2.5)
    assert sum(record["shares"].values()) == pytest.approx(1.0)
    assert record["frames_per_s"] == pytest.approx(400 / 6.0, abs=0.05)  # collection + learner
    assert record["updates_per_s"] == 20 / 4.0


def test_median_reach_counts_a_run_that_never_reached_as_the_longest():
    assert train_speed.median_reach([30.0, None, 10.0]) == 30.0
    assert train_speed.median_reach([30.0, None, None]) is None
    assert train_speed.median_reach([10.0, 20.0, 40.0, None]) == 30.0
    assert train_speed.median_reach([12.0]) == 12.0


def test_watch_stops_a_run_at_its_first_evaluation_at_reach(tmp_path):
    """A stand-in run (a plain Python process writing the two logs as training does, and exiting
    130 on SIGTERM as an interrupted ``marl-manip train`` does) is stopped once it logs 0.9."""
    script = f"""
import signal, sys, time
from pathlib import Path
signal.signal(signal.SIGTERM, lambda *_: sys.exit({train_speed.INTERRUPTED}))
run = Path({str(tmp_path)!r})
(run / "episodes.csv").write_text("episode,frames\\n1,40\\n")
(run / "eval.csv").write_text("episode,frames,success_ratio,system_return\\n0,0,0.1,-5\\n")
time.sleep(0.3)
with open(run / "eval.csv", "a") as f:
    f.write("100,4000,0.92,-1\\n")
time.sleep(60)
"""
    watched = train_speed.watch([sys.executable, "-c", script], tmp_path, stop_at_reach=True)
    assert watched["reach_episode"] == 100 and watched["reach_s"] >= 0.3
    assert watched["first_episode_s"] <= watched["reach_s"] <= watched["process_s"] < 30


def test_watch_reports_a_run_that_fails(tmp_path):
    with pytest.raises(RuntimeError, match="failed: SystemExit: 3|exit status 3"):
        train_speed.watch([sys.executable, "-c", "raise SystemExit(3)"], tmp_path, False)


@pytest.mark.slow
def test_quick_run_writes_the_results_file_and_its_table(tmp_path, capsys):
    train_speed.main(["--quick", "--runs", str(tmp_path / "runs"), "--out-dir", str(tmp_path)])
    payload = json.loads((tmp_path / "train_speed.json").read_text())
    assert payload["name"] == "train_speed" and "before" in payload["load_average"]
    record = payload["results"]["speed"]["quick"]
    assert record["episodes"] >= 8 and record["frames"] > 0 and record["updates"] > 0
    assert 0 < record["first_episode_s"] < record["process_s"]
    assert sum(record["shares"].values()) == pytest.approx(1.0, abs=1e-3)
    assert set(record["seconds"]) >= {"outside_train", "start_up", "collection", "learner"}
    reach = payload["results"]["reach"]["quick"]
    assert reach["seeds"] == [0] and len(reach["reach_s"]) == 1
    assert payload["results"]["import"]["median_s"] > 0
    table = capsys.readouterr().out
    assert table == train_speed.render(payload) + "\n" and "| quick | " in table


def test_render_gives_the_median_over_a_baseline_trees():
    reach = {"seeds": [0, 1, 2], "budget_episodes": 30, "reach_episode": [10, 20, 30]}
    payload = {
        "results": {
            "speed": {},
            "reach": {
                "default": {**reach, "reach_s": [5.0, 6.0, 7.0], "median_s": 6.0},
                "default@abc1234": {**reach, "reach_s": [20.0, 24.0, 30.0], "median_s": 24.0},
            },
        },
        "load_average": {"before": [0.1], "after": [0.2]},
    }
    assert "- default: median s to first 0.9 0.25x that of default@abc1234" in (
        train_speed.render(payload)
    )


def test_watch_runs_the_package_of_the_tree_it_is_given(tmp_path):
    """A baseline tree's run imports that tree's ``marl_manip``, even when started from a checkout
    of another (``python -m`` puts the working directory first on the path)."""
    tree = tmp_path / "tree"
    (tree / "marl_manip").mkdir(parents=True)
    (tree / "marl_manip" / "__init__.py").write_text("")
    (tree / "marl_manip" / "cli.py").write_text(
        "import signal, sys, time\nfrom pathlib import Path\n"
        f"signal.signal(signal.SIGTERM, lambda *_: sys.exit({train_speed.INTERRUPTED}))\n"
        "run = Path(next(a for a in sys.argv if a.startswith('run_dir=')).partition('=')[2])\n"
        "run.mkdir(parents=True)\n"
        "(run / 'episodes.csv').write_text('episode,frames\\n1,40\\n')\n"
        "header = 'episode,frames,success_ratio,system_return'\n"
        "(run / 'eval.csv').write_text(header + '\\n7,0,1.0,0\\n')\n"
        "time.sleep(60)\n"
    )
    run = tmp_path / "run"
    watched = train_speed.watch(train_speed.train_command((), run), run, True, tree=tree)
    assert watched["reach_episode"] == 7, "the run did not use the given tree's package"
