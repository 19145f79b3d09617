"""DA-RL really learns: a clearly non-zero greedy success ratio on two planar arms within budget.

The tolerances are tightened (3 cm L1, 0.05 rad) so that the untrained greedy Q-network succeeds in
none of the evaluation episodes; a broken learner (no updates, wrong targets, a detached loss) stays
near 0, while DA-RL passes 0.5 within 400 episodes (about 10 s here; seeds 0-2 all reached >= 0.8).
"""

from __future__ import annotations

from marl_manip.trainers.config import load_config
from marl_manip.trainers.run_logger import read_csv
from marl_manip.trainers.train import train


def test_da_rl_learns_planar2(tmp_path):
    cfg = load_config(
        [
            "env=planar2",
            "env.pos_tol=0.03",
            "env.ang_tol=0.05",
            "episodes=400",
            "eval_every_episodes=50",
            "eval_episodes=32",
            "algo.eps_anneal_frames=15000",
            "logger=csv",
            "logger.video=false",
            "progress=false",
            f"run_dir={tmp_path / 'run'}",
        ]
    )
    summary = train(cfg)
    evals = read_csv(tmp_path / "run" / "eval.csv")
    assert evals[0]["success_ratio"] <= 0.1, "the untrained policy should fail"
    best = max(r["success_ratio"] for r in evals)
    assert best >= 0.5, (
        f"DA-RL never exceeded a 0.5 greedy success ratio: {[r['success_ratio'] for r in evals]}"
    )
    assert summary["updates"] > 100, summary
