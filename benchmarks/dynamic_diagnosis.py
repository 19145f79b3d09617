"""Why learning in physics is slower than in the kinematic model: the servo's lag, measured.

    python benchmarks/dynamic_diagnosis.py [--num-envs 64] [--out-dir DIR]

On the two-Sawyer task in ``dynamics="dynamic"`` (physics on one thread), measures

* **tracking**: one arm drives one joint with the same action for 6 steps while the other arm
  holds; per step, the measured joint move as a fraction of the commanded ``delta * dt``, and the
  lag ``q_ref - q`` after the 6 steps, in moves (kinematic model: 1.0 every step, lag 0);
* **reset**: ``|q_ref - q|`` right after a reset's settle (the welds' pre-load);
* **Markov**: under uniformly random actions, how much of the next step's joint move
  ``q' - q`` a least-squares linear model explains (held-out R^2) from the paper's state
  ``(q, p)`` and the action's increment, and from that plus the servo state
  ``(q_ref - q, qvel dt)`` (``observation="servo"``);
* **oracle**: the scripted :class:`~marl_manip.envs.oracle.JacobianOracle`'s success and steps per
  episode in both modes, and how random-action episodes end (success, horizon, physics failure);
* tracking and the oracle again with ``configs/env/sawyer2_dynamic.yaml``'s control period
  (:data:`SLOW`: ``dt`` 0.08 s at ``delta`` 0.5 rad/s, 40 substeps: the same move, twice the time).

Writes ``benchmarks/results/dynamic_diagnosis.json`` through ``results_io.write_results`` and
prints the tables BENCHMARKS.md shows, rendered from that file.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from torchrl.envs.utils import step_mdp

from marl_manip.envs import CarryKeys, CooperativeCarryEnv
from marl_manip.envs.oracle import JacobianOracle

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_io import read_results, write_results  # noqa: E402

KEYS = CarryKeys()
TRACK_STEPS = 6
SLOW = {"dt": 0.08, "delta": 0.5, "substeps": 40}
MARKOV_STEPS = 60


def make(num_envs: int, dynamics: str, **kw) -> CooperativeCarryEnv:
    return CooperativeCarryEnv(num_envs, seed=0, dynamics=dynamics, physics_threads=1, **kw)


def tracking(num_envs: int, **kw) -> dict:
    env = make(num_envs, "dynamic", observation="servo", **kw)
    table, j_count = env.task.increments, env.task.num_joints
    rows = []
    for j in range(j_count):
        up = int(torch.nonzero((table[:, j] > 0) & (table.abs().sum(1) == 1))[0])
        actions = torch.zeros(num_envs, env.n_agents, dtype=torch.int64)
        actions[:, 0] = up
        move = float(env.task._moves[up, j])
        td = env.reset()
        ratios = []
        for _ in range(TRACK_STEPS):
            q0 = env.joints
            td = step_mdp(env.step(td.set(KEYS.action, actions)))
            ratios.append(float(((env.joints - q0)[:, 0, j] / move).mean()))
        lag = td[KEYS.state][:, env.task.state_dim - 2 * env.n_agents * j_count + j].double()
        rows.append({"joint": j, "per_step": ratios, "lag_moves": float(lag.mean() / move)})
    env.reset()
    base = env.n_agents * (j_count + 3)
    reset_lag = env.reset()[KEYS.state][:, base : base + env.n_agents * j_count].abs()
    return {
        "joints": rows,
        "reset_lag_rad": {"mean": float(reset_lag.mean()), "max": float(reset_lag.max())},
    }


def markov(num_envs: int) -> dict:
    env = make(num_envs, "dynamic", observation="servo")
    n, j = env.n_agents, env.task.num_joints
    base = n * (j + 3)
    gen = torch.Generator().manual_seed(1)
    xs, ys = [], []
    td = env.reset()
    for _ in range(MARKOV_STEPS):
        actions = torch.randint(env.num_actions, (num_envs, n), generator=gen)
        state = td[KEYS.state].double()
        q0 = env.joints
        td = env.step(td.set(KEYS.action, actions))
        moves = env.task._moves[actions].reshape(num_envs, -1)
        live = ~td["next", KEYS.done].squeeze(-1)
        xs.append(torch.cat([state, moves], -1)[live])
        ys.append((env.joints - q0).reshape(num_envs, -1)[live])
        td = step_mdp(td)
    x, y = torch.cat(xs).numpy(), torch.cat(ys).numpy()
    split = len(x) * 3 // 4
    paper_cols = list(range(base)) + list(range(x.shape[1] - n * j, x.shape[1]))

    def r2(cols: list[int]) -> float:
        a = np.c_[x[:, cols], np.ones(len(x))]
        coef, *_ = np.linalg.lstsq(a[:split], y[:split], rcond=None)
        res = y[split:] - a[split:] @ coef
        return float(1 - res.var(0).sum() / y[split:].var(0).sum())

    return {
        "transitions": int(len(x)),
        "r2_paper_state": r2(paper_cols),
        "r2_servo_state": r2(list(range(x.shape[1]))),
    }


def episodes(num_envs: int, dynamics: str, policy: str, **kw) -> dict:
    """One episode per instance under the oracle or uniformly random actions: how they end and
    the mean steps of the successful ones."""
    env = make(num_envs, dynamics, **kw)
    td = env.reset()
    oracle = JacobianOracle(env)
    gen = torch.Generator().manual_seed(2)
    steps = torch.zeros(num_envs)
    done = torch.zeros(num_envs, dtype=torch.bool)
    won = torch.zeros(num_envs, dtype=torch.bool)
    failed = torch.zeros(num_envs, dtype=torch.bool)
    for _ in range(env.config.horizon):
        if policy == "oracle":
            td = oracle(td)
        else:
            shape = (num_envs, env.n_agents)
            td.set(KEYS.action, torch.randint(env.num_actions, shape, generator=gen))
        out = env.step(td)
        nxt = out["next"]
        steps[~done] += 1
        fresh = nxt[KEYS.done].squeeze(-1) & ~done
        won |= nxt[KEYS.success].squeeze(-1) & fresh
        failed |= nxt[KEYS.physics_failure].squeeze(-1) & fresh
        done |= fresh
        td = step_mdp(out)
        if done.all():
            break
    return {
        "episodes": num_envs,
        "success": int(won.sum()),
        "horizon": int((~won & ~failed).sum()),
        "physics_failure": int(failed.sum()),
        "mean_steps_of_successes": float(steps[won].mean()) if won.any() else None,
    }


def render(payload: dict) -> str:
    """The markdown tables of a ``dynamic_diagnosis`` results file (what BENCHMARKS.md shows)."""
    res = payload["results"]
    joints = [row["joint"] for row in res["tracking"]["joints"]]
    lines = [
        "| dt s | arm 0 drives one joint, arm 1 holds: per joint | "
        + " | ".join(f"joint {j}" for j in joints)
        + " |",
        "|---|---" + "|---" * len(joints) + "|",
    ]
    for dt, key in (("0.04", "tracking"), (str(SLOW["dt"]), "tracking_slow")):
        rows = res[key]["joints"]
        for label, value in (
            ("joint move in step 1, in moves", lambda r: f"{r['per_step'][0]:.2f}"),
            (f"joint move in step {TRACK_STEPS}, in moves", lambda r: f"{r['per_step'][-1]:.2f}"),
            (f"lag q_ref - q after step {TRACK_STEPS}, moves", lambda r: f"{r['lag_moves']:.1f}"),
        ):
            lines.append(f"| {dt} | {label} | " + " | ".join(map(value, rows)) + " |")
    reset, mk = res["tracking"]["reset_lag_rad"], res["markov"]
    lines += [
        "",
        f"After a reset's settle: |q_ref - q| mean {reset['mean']:.3f} rad, max "
        f"{reset['max']:.3f} rad (one move: {res['move_rad']:.2f} rad).",
        "",
        "The next joint move q' - q, held-out R^2 of a linear model under random actions: "
        f"{mk['r2_paper_state']:.3f} from (q, p) and the action, {mk['r2_servo_state']:.3f} "
        "with the servo state (q_ref - q, qvel dt) too.",
        "",
    ]
    modes = list(dict.fromkeys(key.split("/")[0] for key in res["episodes"]))
    slow = f" (dt {SLOW['dt']})"
    lines += [
        "| policy: successes / episodes, mean steps of successes (horizon, physics failures) | "
        + " | ".join(mode.replace("_slow", slow) for mode in modes)
        + " |",
        "|---|" + "---|" * len(modes),
    ]
    for policy in dict.fromkeys(key.split("/")[1] for key in res["episodes"]):
        cells = []
        for mode in modes:
            ep = res["episodes"].get(f"{mode}/{policy}")
            if ep is None:
                cells.append("–")
                continue
            mean = ep["mean_steps_of_successes"]
            cells.append(
                f"{ep['success']}/{ep['episodes']}, {'–' if mean is None else f'{mean:.1f}'} "
                f"({ep['horizon']}, {ep['physics_failure']})"
            )
        lines.append(f"| {policy} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument(
        "--out-dir", default=None, help="results folder (default benchmarks/results)"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    probe = make(1, "kinematic")
    results = {
        "move_rad": probe.config.delta * probe.config.dt,
        "tracking": tracking(args.num_envs),
        "tracking_slow": tracking(args.num_envs, **SLOW),
        "markov": markov(args.num_envs),
        "episodes": {
            f"{mode}/{policy}": episodes(args.num_envs, mode, policy)
            for mode in ("kinematic", "dynamic")
            for policy in ("oracle", "random")
        },
    }
    results["episodes"]["dynamic_slow/oracle"] = episodes(
        args.num_envs, "dynamic", "oracle", **SLOW
    )
    path = write_results(
        "dynamic_diagnosis", results, out_dir=args.out_dir, settings={"num_envs": args.num_envs}
    )
    print(render(read_results(path)))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
