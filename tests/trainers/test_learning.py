"""Every algorithm the trainer offers learns; DA-RL, in the default suite, reaches and holds.

**DA-RL (default suite).** Two planar arms with the default tolerances (5 cm, 0.1 rad), DA-RL on
minibatches of 256 at a constant learning rate (``algo.batch_size=256 algo.lr_end=null``), 600
episodes, a greedy evaluation of 100 fresh episodes every 50 (the cell ``planar2`` of
``benchmarks/stability.py``, variant ``da_rl:batch_256``). That learner passes at every seed
measured; DA-RL's defaults (2048, the rate annealed) pass at 9 of seeds 0-9 on this cell (seed 8
ends at 0.78 and 0.72) while they hold better on two Sawyers, the cell they were chosen on.
Asserted: the untrained policy fails most episodes; an evaluation reaches 0.9; from that one on,
the median evaluation is >= 0.9 and the last or the one before it is >= 0.9; the final return is
above the untrained one. The learner does not *hold* in the strict sense (single evaluations after
the first 0.9 can drop far below it), so the test asserts the median and the end, not every
evaluation. Measured at seeds 0-9 on a 2-core AMD EPYC (the ``da_rl:batch_256`` row of
``benchmarks/results/stability.json``, BENCHMARKS.md "Reach and hold"): untrained 0.32 at seed 0
and 0.00 elsewhere; first 0.9 at episode 103-272 (median 212); median from then on 0.99-1.00; the
better of the last two 0.98-1.00, every seed passing with a margin; the lowest evaluation after the
first 0.9 is 0.00-0.95 (5 of 10 stay >= 0.8). The same numbers on two AMD EPYC machines, one with
AVX-512 and one without. A learner that does not learn (``algo.lr=1e-12``) fails it.

**The others (slow).** Two planar arms, mostly with tightened tolerances (3 cm L1, 0.05 rad); the
untrained greedy policy succeeds in none of the 32 evaluation episodes (asserted); the *final*
evaluation is held against a required ratio, below what each algorithm reaches at seed 0 in its
episode budget. QMIX's greedy success swings from one evaluation to the next under the tight
tolerances, so its test uses the default ones.
"""

from __future__ import annotations

import pytest

from marl_manip.trainers.config import load_config
from marl_manip.trainers.run_logger import read_csv
from marl_manip.trainers.train import train

from .test_train_e2e import _check_best

PLANAR2 = [
    "env=planar2",
    "eval_every_episodes=50",
    "eval_episodes=32",
    "algo.eps_anneal_frames=15000",
    "logger=csv",
    "logger.video=false",
    "progress=false",
]
TIGHT = ["env.pos_tol=0.03", "env.ang_tol=0.05"]
# algo: (episodes, required final success ratio, env and seed overrides)
BUDGET = {
    "vdn": (400, 0.8, TIGHT),
    "gt_rl": (400, 0.8, [*TIGHT, "algo.batch_size=256", "algo.lr_end=null"]),  # as measured
    "central_dqn": (1000, 0.5, TIGHT),
    "qmix": (600, 0.4, []),
}


def _learns(algo: str, tmp_path) -> None:
    episodes, required, env = BUDGET[algo]
    run = tmp_path / "run"
    cfg = load_config([f"algo={algo}", *PLANAR2, *env, f"episodes={episodes}", f"run_dir={run}"])
    summary = train(cfg)
    evals = read_csv(run / "eval.csv")
    untrained, final = evals[0], evals[-1]
    curve = [r["success_ratio"] for r in evals]
    assert untrained["episode"] == 0 and untrained["success_ratio"] == 0.0, (
        f"the untrained {algo} policy should fail every episode: {curve}"
    )
    assert final["episode"] == summary["episodes"] >= episodes, "the last evaluation is not final"
    assert final["success_ratio"] >= required, (
        f"{algo}: final greedy success ratio {final['success_ratio']:.2f} < {required} "
        f"after {summary['episodes']} episodes (curve {curve})"
    )
    assert final["system_return"] > untrained["system_return"], (
        f"{algo}: final return {final['system_return']:.1f} is not above the untrained "
        f"{untrained['system_return']:.1f}"
    )
    assert summary["final_success"] == final["success_ratio"]
    _check_best(summary, evals)


REACH = 0.9


@pytest.mark.starts_first
def test_da_rl_reaches_and_holds_planar2(tmp_path):
    run = tmp_path / "run"
    overrides = ["env=planar2", "algo.eps_anneal_frames=15000", "episodes=600"]
    overrides += ["algo.batch_size=256", "algo.lr_end=null"]
    overrides += ["eval_every_episodes=50", "eval_episodes=100", "logger=csv"]
    overrides += ["logger.video=false", "progress=false", f"run_dir={run}"]
    summary = train(load_config(overrides))
    evals = read_csv(run / "eval.csv")
    curve = [round(r["success_ratio"], 2) for r in evals]
    untrained, final = evals[0], evals[-1]
    assert untrained["episode"] == 0 and untrained["success_ratio"] < 0.5, curve
    assert final["episode"] == summary["episodes"] >= 600, "the last evaluation is not final"
    first = next((i for i, r in enumerate(evals) if r["success_ratio"] >= REACH), None)
    assert first is not None, f"DA-RL never reaches {REACH} in 600 episodes: {curve}"
    after = sorted(r["success_ratio"] for r in evals[first:])
    median = (after[(len(after) - 1) // 2] + after[len(after) // 2]) / 2
    assert median >= REACH, f"median {median:.2f} < {REACH} after reaching it: {curve}"
    assert max(curve[-2:]) >= REACH, f"neither of the last two evaluations is >= {REACH}: {curve}"
    assert final["system_return"] > untrained["system_return"], curve
    _check_best(summary, evals)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["gt_rl", "vdn", "qmix", "central_dqn"])
def test_algorithm_learns_planar2(algo, tmp_path):
    _learns(algo, tmp_path)


@pytest.mark.slow
def test_da_rl_learns_the_sawyer_carry_in_physics(tmp_path):
    """``env=sawyer2_dynamic`` with its defaults (servo state, dt 0.08 s): DA-RL seed 3 reaches
    0.94 at episode 705 and ends 1,500 episodes at 1.00 (BENCHMARKS.md, about 3 min here)."""
    run = tmp_path / "run"
    overrides = ["env=sawyer2_dynamic", "env.physics_threads=1", "episodes=1500", "seed=3"]
    overrides += ["algo.share_params=true", "algo.batch_size=256", "algo.lr_end=null"]  # measured
    overrides += ["eval_every_episodes=100", "logger=csv", "logger.video=false", "progress=false"]
    summary = train(load_config([*overrides, f"run_dir={run}"]))
    curve = [r["success_ratio"] for r in read_csv(run / "eval.csv")]
    assert curve[0] == 0.0 and summary["final_success"] >= 0.8, curve
