"""Why a learner that reached the target falls off it: what moves, measured on collapsing runs.

    python benchmarks/collapse_diagnosis.py [--cell planar2] [--env NAME] [--algo da_rl]
                                            [--seeds 2 8 1]
    python benchmarks/collapse_diagnosis.py --summary     # the tables, from the results file alone
    python benchmarks/collapse_diagnosis.py --quick --out-dir /tmp/collapse   # smoke run (tiny)

Each run is one of ``benchmarks/stability.py``'s (the cell's overrides, ``--env`` replacing its
``env=``, and the algorithm's defaults), trained by ``train(cfg, on_batch=...)`` in this process,
bit for bit the run ``marl-manip train`` makes: the probe only reads the learner. It measures:

* **per batch** (``algo.utd`` updates): the greedy joint action on a fixed probe set of states
  (:data:`PROBE_RANDOM` from uniformly random rollouts, :data:`PROBE_NEAR_GOAL` near the goal from
  epsilon-noisy rollouts of the scripted :class:`~marl_manip.envs.oracle.JacobianOracle`, drawn
  once before training); the *churn* is the fraction of probe states whose greedy action changed
  since the previous batch (Schaul et al., NeurIPS 2022), per robot and for the joint action,
  over all probe states and the near-goal ones. Divided by ``utd`` it is a lower bound on the
  mean churn of one update (a state that changed after the batch changed in one of its updates).
  Also the mean greedy Q on the probe states, epsilon and the learning rate.
* **at every evaluation** (the trainer's own: the same ``eval_episodes`` episodes of the same eval
  env, replayed on a copy of it, so the success ratio is the one in ``eval.csv``; checked):
  the greedy Q at the start state against the discounted return the episode obtained (per robot,
  ``gamma`` of the algorithm; returns cut at the horizon), and ``Q - G`` over the steps of the
  successful episodes (exact returns); the TD error (RMS, per robot) on the replay's near-goal
  transitions (every robot within :data:`NEAR_GOAL` times ``pos_tol`` and the posture within
  :data:`NEAR_GOAL` times ``ang_tol``), split into success (terminal) and other ones, and on the
  latest transitions; the replay's share of success and near-goal transitions, overall and among
  the frames since the previous evaluation; the probe churn and the mean ``|Delta Q|`` since the
  previous evaluation; and what the failing greedy episodes do (:func:`failure_behaviour`).
* **at a collapse** (an evaluation below the cell's hold floor after one at its reach threshold):
  each robot's network put back to its weights at the last evaluation at the reach threshold,
  the others kept, and evaluated on one fixed set of episodes beside the current policy and the
  whole last-good one: which robot's policy broke.

Writes ``benchmarks/results/collapse_diagnosis.json`` (``--out-dir``) through
``results_io.write_results`` and prints the tables rendered from it (:func:`render`).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from marl_manip.envs import CarryKeys, CooperativeCarryEnv, JacobianOracle
from marl_manip.envs.rewards import l1_distance, object_rotation_angle
from marl_manip.modules.agent_mlp import AgentMLP
from marl_manip.trainers.algorithms import ACTION, ACTION_VALUE, CHOSEN_VALUE, JOINT_Q
from marl_manip.trainers.config import TrainConfig, load_config
from marl_manip.trainers.run_logger import read_csv
from marl_manip.trainers.train import BatchInfo, train

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_io import RESULTS_DIR, read_results, write_results  # noqa: E402
from stability import CELLS, QUICK, Cell, train_command  # noqa: E402

KEYS = CarryKeys()
ALGOS = ("da_rl", "gt_rl")  # one network per robot: each can be put back on its own
#: The runs diagnosed by default (algorithm, seed): planar2 runs that fall below the hold floor
#: after reaching the target (DA-RL: benchmarks/results/stability.json; GT-RL: that cell's runs at
#: seeds 0-5, of which these three fall).
DEFAULT_RUNS = (("da_rl", 2), ("da_rl", 8), ("da_rl", 1), ("gt_rl", 1), ("gt_rl", 3), ("gt_rl", 4))
PROBE_RANDOM = 512  # probe states from uniformly random rollouts
PROBE_NEAR_GOAL = 512  # probe states near the goal, from noisy oracle rollouts
ORACLE_EPSILON = 0.3  # the oracle's rollouts take a uniformly random action this often
NEAR_GOAL = 2.0  # near the goal: every distance and the angle within this many tolerances
TD_RECENT = 2048  # the TD error is measured on the latest this many transitions of each kind
TAIL_STEPS = 20  # the last steps of a failing episode whose motion is described
SWAP_SEED = 424_242  # the episodes of the swap test (one set for every variant)
PROBE_SEED = 31_337
EVAL_SEED = 99_991  # the trainer's eval env: cfg.seed + this (trainers/train.py)


# ------------------------------------------------------------------ geometry and the policy's Q
def goal_ratios(ee: torch.Tensor, targets: torch.Tensor, cfg: TrainConfig) -> torch.Tensor:
    """``[*B, N + 1]``: each robot's L1 distance over ``pos_tol``, then the posture angle over
    ``ang_tol``; success is every entry <= 1."""
    dist = l1_distance(ee, targets) / cfg.env.pos_tol  # [*B, N]
    angle = object_rotation_angle(ee, targets) / cfg.env.ang_tol  # [*B]
    return torch.cat([dist, angle.unsqueeze(-1)], -1)


def state_ratios(state: torch.Tensor, env: CooperativeCarryEnv, cfg: TrainConfig) -> torch.Tensor:
    """:func:`goal_ratios` of common states ``[B, state_dim]`` (``s = (q, p[, targets], ...)``)."""
    n, j = env.n_agents, env.task.num_joints
    ee = state[:, n * j : n * j + 3 * n].double().view(-1, n, 3)
    if env.task.config.target == "random":
        targets = state[:, n * (j + 3) : n * (j + 6)].double().view(-1, n, 3)
    else:
        targets = env.targets[:1].expand(len(state), -1, -1)
    return goal_ratios(ee, targets, cfg)


def greedy_q(td: TensorDictBase) -> torch.Tensor:
    """Each robot's Q at the joint action the policy chose ``[B, N]`` (DA-RL: its own head at its
    own action; GT-RL: its joint-action Q at the equilibrium action)."""
    chosen = td.get(CHOSEN_VALUE, None)
    if chosen is not None:
        return chosen[..., 0]
    joint = td.get(JOINT_Q)  # [B, N, A_1, ..., A_N]
    b, n = joint.shape[:2]
    flat = joint.reshape(b, n, -1)
    action = td.get(ACTION)  # [B, N]
    radix = joint.shape[-1] ** torch.arange(n - 1, -1, -1)
    index = (action * radix).sum(-1)  # [B]
    return flat.gather(-1, index.view(b, 1, 1).expand(b, n, 1))[..., 0]


def action_gap(td: TensorDictBase) -> torch.Tensor:
    """Each robot's gap ``[B, N]`` between its best and second-best action's Q, the others' actions
    held at the greedy joint action (DA-RL: its own head; GT-RL: its joint-action Q's row)."""
    per_robot = td.get(ACTION_VALUE, None)  # [B, N, A]
    if per_robot is None:
        joint = td.get(JOINT_Q)  # [B, N, A_1, ..., A_N]
        b, n = joint.shape[:2]
        action = td.get(ACTION)
        rows = []
        for k in range(n):  # the others' greedy actions fixed, robot k's own axis left
            index = [action[:, j] if j != k else slice(None) for j in range(n)]
            rows.append(joint[:, k][(torch.arange(b), *index)])  # [B, A_k]
        per_robot = torch.stack(rows, 1)
    top = per_robot.topk(2, dim=-1).values
    return top[..., 0] - top[..., 1]


def greedy(policy, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The greedy joint action ``[P, N]``, its Q ``[P, N]`` and :func:`action_gap` ``[P, N]`` at
    observations ``[P, N, obs_dim]``."""
    group = TensorDict({KEYS.observation[-1]: obs}, batch_size=obs.shape[:2])
    td = TensorDict({KEYS.group: group}, batch_size=obs.shape[:1])
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = policy(td)
    return td.get(ACTION).clone(), greedy_q(td).clone(), action_gap(td)


def robot_networks(policy) -> AgentMLP:
    """The policy's per-robot network (its parameters ``[N, ...]``)."""
    (net,) = [m for m in policy.modules() if isinstance(m, AgentMLP)]
    if net.share_params:
        raise ValueError(
            "the policy shares one network between the robots (algo.share_params=true); "
            "expected one network per robot, whose weights can be put back robot by robot"
        )
    return net


# ------------------------------------------------------------------ the probe set
def probe_states(cfg: TrainConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """The probe set, fixed before training: observations ``[P, N, obs_dim]`` and ``near [P]``
    (near the goal). Draws from its own generators only (no global RNG)."""
    gen = torch.Generator().manual_seed(cfg.seed + PROBE_SEED)
    kw = cfg.carry_kwargs()
    random_obs = _rollout_states(CooperativeCarryEnv(16, seed=cfg.seed + PROBE_SEED, **kw), gen)
    env = CooperativeCarryEnv(64, seed=cfg.seed + PROBE_SEED + 1, **kw)
    oracle_obs, ratios = _rollout_states(env, gen, JacobianOracle(env), with_ratios=cfg)
    near = oracle_obs[(ratios <= NEAR_GOAL).all(-1)]
    pick = torch.randperm(len(random_obs), generator=gen)[:PROBE_RANDOM]
    pick_near = torch.randperm(len(near), generator=gen)[:PROBE_NEAR_GOAL]
    obs = torch.cat([random_obs[pick], near[pick_near]])
    flags = torch.zeros(len(obs), dtype=torch.bool)
    flags[len(pick) :] = True
    return obs, flags


def _rollout_states(env, gen, oracle=None, with_ratios=None):
    """Every observation of one horizon of ``env``'s instances (random or epsilon-oracle actions),
    ``[B * T, N, obs_dim]`` (and their goal ratios ``[B * T, N + 1]`` with ``with_ratios=cfg``)."""
    td, obs, ratios = env.reset(), [], []
    b, n = env.batch_size[0], env.n_agents
    for _ in range(env.config.horizon):
        action = torch.randint(env.num_actions, (b, n), generator=gen)
        if oracle is not None:
            scripted = oracle(td).get(KEYS.action)
            action = torch.where(torch.rand(b, n, generator=gen) < ORACLE_EPSILON, action, scripted)
        td.set(KEYS.action, action)
        td = step_mdp(env.step(td))
        obs.append(td.get(KEYS.observation))
        if with_ratios is not None:
            ratios.append(goal_ratios(env.end_effectors, env.targets, with_ratios))
    env.close()
    obs = torch.cat(obs)
    return (obs, torch.cat(ratios)) if with_ratios is not None else obs


# ------------------------------------------------------------------ greedy episodes
def greedy_episodes(env: CooperativeCarryEnv, policy, cfg: TrainConfig) -> dict:
    """One greedy episode per instance of ``env``, stepped as ``episode_outcomes`` steps them (the
    same draws from the env's generator), recording per step ``[T, B, ...]``: each robot's greedy
    Q, reward and action, the goal ratios after the step, and whether the episode was live."""
    b = env.batch_size[0]
    td = env.reset()
    finished = torch.zeros(b, dtype=torch.bool)
    success = torch.zeros(b, dtype=torch.bool)
    rec = {"q": [], "reward": [], "action": [], "ratios": [], "ee": [], "live": []}
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        for _ in range(env.config.horizon):
            td = policy(td)
            rec["q"].append(greedy_q(td))
            rec["action"].append(td.get(ACTION).clone())
            td = env.step(td)
            nxt = td.get("next")
            rec["live"].append(~finished)
            rec["reward"].append(nxt.get(KEYS.reward)[..., 0])
            rec["ratios"].append(goal_ratios(env.end_effectors, env.targets, cfg))
            rec["ee"].append(env.end_effectors)
            success |= ~finished & nxt.get(KEYS.success)[..., 0]
            finished |= nxt.get(KEYS.done)[..., 0]
            if finished.all():
                break
            td = step_mdp(td)
    out = {k: torch.stack(v) for k, v in rec.items()}
    out["success"] = success
    return out


def discounted_returns(reward: torch.Tensor, live: torch.Tensor, gamma: float) -> torch.Tensor:
    """``G_t = sum_i gamma^i r_{t+i}`` over each episode's live steps ``[T, B, N]`` (0 after its
    end; cut at the last recorded step)."""
    reward = reward * live.unsqueeze(-1)
    out = torch.zeros_like(reward)
    running = torch.zeros_like(reward[0])
    for t in range(len(reward) - 1, -1, -1):
        running = reward[t] + gamma * running
        out[t] = running
    return out


def q_against_returns(ep: dict, gamma: float) -> dict:
    """Greedy Q against the discounted returns obtained, per robot."""
    g = discounted_returns(ep["reward"].double(), ep["live"], gamma)
    q = ep["q"].double()
    live = ep["live"] & ep["success"].unsqueeze(0)  # the steps of successful episodes
    gap = [float((q - g)[..., k][live].mean()) if live.any() else None for k in range(q.shape[-1])]
    return {
        "q0": q[0].mean(0).tolist(),
        "return0": g[0].mean(0).tolist(),
        "q_minus_return_success_steps": gap,
        "q_abs_mean": float(q[ep["live"]].abs().mean()),
    }


def failure_behaviour(ep: dict) -> dict:
    """What the failed greedy episodes do: closest approach and end (the largest of the robots'
    distance and the posture ratios, 1 = tolerance), the per-robot motion and action reversals
    (a joint's ``+`` move right after its ``-`` move or back) over the last :data:`TAIL_STEPS`
    steps, and a verdict per episode: ``near_goal_stalls`` (ends within :data:`NEAR_GOAL`
    tolerances, its end effectors moving under 2 mm a step), ``near_goal_moves`` (ends near, moving
    more), ``drifts_away`` (ends farther than NEAR_GOAL tolerances after coming within them) or
    ``never_near``."""
    failed = ~ep["success"]
    count = int(failed.sum())
    if count == 0:
        return {"failed": 0}
    worst = ep["ratios"][:, failed].amax(-1)  # [T, F]
    closest, end = worst.min(0).values, worst[-1]
    tail = ep["ee"][-TAIL_STEPS:, failed]  # [t, F, N, 3]
    motion = (tail[1:] - tail[:-1]).abs().sum(-1).mean(0)  # [F, N] m per step
    actions = ep["action"][-TAIL_STEPS:, failed]  # [t, F, N]
    prev, cur = actions[:-1], actions[1:]
    moving = (prev > 0) & (cur > 0)
    reversal = moving & ((prev - 1) // 2 == (cur - 1) // 2) & (prev != cur)
    noop = (actions == 0).float().mean(0)  # [F, N]
    stalls = motion.max(-1).values < 0.002
    near_end = end <= NEAR_GOAL
    verdict = {
        "near_goal_stalls": int((near_end & stalls).sum()),
        "near_goal_moves": int((near_end & ~stalls).sum()),
        "drifts_away": int((~near_end & (closest <= NEAR_GOAL)).sum()),
        "never_near": int((~near_end & (closest > NEAR_GOAL)).sum()),
    }
    end_ratios = ep["ratios"][-1, failed]  # [F, N + 1]
    n = end_ratios.shape[-1] - 1
    return {
        "failed": count,
        "verdict": verdict,
        "closest_median": float(closest.median()),
        "end_median": float(end.median()),
        "robot_within_tol_at_end": [
            float((end_ratios[:, k] <= 1).float().mean()) for k in range(n)
        ],
        "angle_within_tol_at_end": float((end_ratios[:, n] <= 1).float().mean()),
        "robot_motion_mm_per_step": (motion.mean(0) * 1000).tolist(),
        "robot_reversal_rate": reversal.float().mean((0, 1)).tolist(),
        "robot_noop_share": noop.mean(0).tolist(),
        "distinct_actions_in_tail": [
            float(np.mean([len(set(actions[:, f, k].tolist())) for f in range(count)]))
            for k in range(n)
        ],
    }


# ------------------------------------------------------------------ the probe during training
@dataclass
class _Snapshot:
    episode: int
    weights: dict[str, torch.Tensor]


class CollapseProbe:
    """``train``'s ``on_batch`` callback: measures churn per batch and everything else at the
    trainer's evaluation points (module docstring). ``records`` holds the result."""

    def __init__(self, cfg: TrainConfig, cell: Cell) -> None:
        self.cfg, self.cell = cfg, cell
        self.probe_obs, self.probe_near = probe_states(cfg)
        kw = cfg.carry_kwargs()
        # The trainer's eval env, replayed: past the untrained evaluation (not every episode of it
        # succeeds, so it runs the whole horizon whatever the policy does).
        self.eval_env = CooperativeCarryEnv(cfg.eval_episodes, seed=cfg.seed + EVAL_SEED, **kw)
        _horizon_of_noops(self.eval_env)
        self.next_eval = cfg.eval_every_episodes
        self.prev_actions = self.prev_eval_actions = self.prev_eval_q = None
        self.prev_replay = self.eval_batch = 0  # replay rows and batches at the last evaluation
        self.good: _Snapshot | None = None
        self.reached = False
        self.batches: list[dict] = []
        self.evals: list[dict] = []

    def __call__(self, info: BatchInfo) -> None:
        actions, q, gap = greedy(info.policy, self.probe_obs)
        row = {
            "episodes": info.counters["episodes"],
            "updates": info.counters["updates"],
            "epsilon": round(info.epsilon, 5),
            "lr": info.learning_rate,
            "q_probe": q.mean(0).tolist(),
        }
        if self.prev_actions is not None:
            row.update(_churn(self.prev_actions, actions, self.probe_near))
        self.prev_actions = actions
        self.batches.append(row)
        episodes = info.counters["episodes"]
        if episodes >= self.next_eval:  # the trainer's schedule (trainers/train.py)
            self._evaluate(info, actions, q, gap)
            every = self.cfg.eval_every_episodes
            self.next_eval += every * math.ceil((episodes - self.next_eval + 1) / every)
        if episodes >= self.cfg.episodes and self._last_eval_episode() != episodes:
            self._evaluate(info, actions, q, gap)  # the trainer's final evaluation

    def _evaluate(self, info: BatchInfo, actions, q, gap) -> None:
        cfg, policy = self.cfg, info.policy
        ep = greedy_episodes(self.eval_env, policy, cfg)
        success = float(ep["success"].float().mean())
        row = {
            "episode": info.counters["episodes"],
            "frames": info.counters["frames"],
            "updates": info.counters["updates"],
            "epsilon": info.epsilon,
            "lr": info.learning_rate,
            "success": success,
            # the undiscounted system return, as the trainer's evaluation sums it
            "system_return": float((ep["reward"].sum(-1) * ep["live"]).sum(0).mean()),
            "q": q_against_returns(ep, cfg.algo.gamma),
            "behaviour": failure_behaviour(ep),
            "action_gap_near_goal": gap[self.probe_near].mean(0).tolist(),
            "action_gap_median_near_goal": gap[self.probe_near].median(0).values.tolist(),
            # greedy no-op (action 0, no joint moves) on the probe states, per robot
            "noop_share_probe": (actions == 0).float().mean(0).tolist(),
            "noop_share_probe_near_goal": (actions[self.probe_near] == 0).float().mean(0).tolist(),
        }
        row.update(self._replay(info))
        churn = [b for b in self.batches[self.eval_batch :] if "churn" in b]
        self.eval_batch = len(self.batches)
        utd = cfg.algo.utd
        row["churn_per_update"] = {
            key: float(np.mean([b[key] for b in churn])) / utd if churn else None
            for key in ("churn", "churn_near_goal")
        }
        row["churn_per_update"]["robots"] = (
            (np.mean([b["churn_robots"] for b in churn], 0) / utd).tolist() if churn else None
        )
        if self.prev_eval_actions is not None:
            row["since_last_eval"] = {
                **_churn(self.prev_eval_actions, actions, self.probe_near),
                "q_drift": (q - self.prev_eval_q).abs().mean(0).tolist(),
            }
        self.prev_eval_actions, self.prev_eval_q = actions, q
        if self.reached and success < self.cell.hold and self.good is not None:
            row["swap"] = self._swap_test(policy)
        if success >= self.cell.reach:
            self.reached = True
            net = robot_networks(policy)
            self.good = _Snapshot(
                row["episode"], {k: v.detach().clone() for k, v in net.named_parameters()}
            )
        self.evals.append(row)

    def _last_eval_episode(self) -> int:
        return self.evals[-1]["episode"] if self.evals else 0

    def _replay(self, info: BatchInfo) -> dict:
        size = len(info.replay)
        rows = info.replay[:size]
        state = rows.get(("next", KEYS.state))
        terminal = rows.get(("next", KEYS.terminated))[:, 0]
        near = (state_ratios(state, self.eval_env, self.cfg) <= NEAR_GOAL).all(-1)
        window = slice(self.prev_replay, size)
        self.prev_replay = size
        out = {
            "replay": {
                "size": size,
                "success_share": float(terminal.float().mean()),
                "near_goal_share": float(near.float().mean()),
                "window_success_share": float(terminal[window].float().mean()),
                "window_near_goal_share": float(near[window].float().mean()),
            },
            "td_rms": {
                "near_goal": _td_rms(info.loss, rows, near),
                "near_goal_success": _td_rms(info.loss, rows, near & terminal),
                "near_goal_other": _td_rms(info.loss, rows, near & ~terminal),
                "recent": _td_rms(info.loss, rows, torch.ones_like(near)),
            },
        }
        out["td_rms"]["near_goal_count"] = int(near.sum())
        return out

    def _swap_test(self, policy) -> dict:
        """Success with each robot's network put back to the last good evaluation's weights (the
        others kept), the current policy and the whole last-good one, on one set of episodes."""
        net = robot_networks(policy)
        current = {k: v.detach().clone() for k, v in net.named_parameters()}
        n = net.n_agents

        def success_with(restored: list[int]) -> float:
            with torch.no_grad():
                for name, p in net.named_parameters():
                    p.copy_(current[name])
                    for k in restored:
                        p[k].copy_(self.good.weights[name][k])
            env = CooperativeCarryEnv(
                self.cfg.eval_episodes, seed=self.cfg.seed + SWAP_SEED, **self.cfg.carry_kwargs()
            )
            result = float(greedy_episodes(env, policy, self.cfg)["success"].float().mean())
            env.close()
            return result

        out = {
            "good_episode": self.good.episode,
            "current": success_with([]),
            "restored_robot": [success_with([k]) for k in range(n)],
            "restored_all": success_with(list(range(n))),
        }
        with torch.no_grad():  # the learner as it was: training goes on from it
            for name, p in net.named_parameters():
                p.copy_(current[name])
        return out


def _horizon_of_noops(env: CooperativeCarryEnv) -> None:
    td = env.reset()
    for _ in range(env.config.horizon):
        td.set(KEYS.action, torch.zeros(env.batch_size[0], env.n_agents, dtype=torch.int64))
        td = step_mdp(env.step(td))


def _churn(before: torch.Tensor, after: torch.Tensor, near: torch.Tensor) -> dict:
    changed = before != after  # [P, N]
    joint = changed.any(-1)
    return {
        "churn": float(joint.float().mean()),
        "churn_near_goal": float(joint[near].float().mean()),
        "churn_robots": changed.float().mean(0).tolist(),
    }


def _td_rms(loss, rows: TensorDictBase, mask: torch.Tensor) -> list[float] | None:
    """Per-robot RMS TD error of ``loss`` on the latest :data:`TD_RECENT` replay ``rows`` where
    ``mask`` holds (``None`` where there are none)."""
    index = torch.nonzero(mask)[-TD_RECENT:, 0]
    if len(index) == 0:
        return None
    with torch.no_grad():
        out = loss(rows[index])
    return out.get(("agents", "td_error")).sqrt().tolist()


# ------------------------------------------------------------------ runs and the results file
def run_config(cell: Cell, algo: str, seed: int, run_dir: Path, env: str | None) -> TrainConfig:
    """The config of ``benchmarks/stability.py``'s run (``env`` replacing the cell's ``env=``),
    started afresh."""
    if env:
        kept = [o for o in cell.overrides if not o.startswith("env=")]
        cell = dataclasses.replace(cell, overrides=(*kept, f"env={env}"))
    command = train_command(cell, algo, seed, run_dir)
    return load_config([o for o in command[command.index("train") + 1 :] if o != "resume=true"])


def quick_cell(cell: Cell) -> Cell:
    """The smoke run's cell: tiny, and every evaluation reaches (so that collapses occur)."""
    return Cell((*cell.overrides, *QUICK), 8, eval_every=4, eval_episodes=8, reach=0.0)


def diagnose(cell: Cell, algo: str, seed: int, run_dir: Path, env: str | None) -> dict:
    """One run, trained from scratch in ``run_dir`` with the probe: its evaluations and batches."""
    shutil.rmtree(run_dir, ignore_errors=True)
    cfg = run_config(cell, algo, seed, run_dir, env)
    probe = CollapseProbe(cfg, cell)
    summary = train(cfg, on_batch=probe)
    trainer = {int(r["episode"]): r for r in read_csv(run_dir / "eval.csv")}
    for row in probe.evals:
        own = trainer.get(row["episode"], {})
        row["trainer_success"] = own.get("success_ratio")
        row["trainer_system_return"] = own.get("system_return")
    return {
        "probe": {"size": len(probe.probe_obs), "near_goal": int(probe.probe_near.sum())},
        "untrained_success": trainer[0]["success_ratio"],
        "evals": probe.evals,
        "batches": probe.batches,
        "wall_clock_s": round(summary["wall_clock_s"], 1),
    }


def _fmt(values, digits: int = 2) -> str:
    if values is None:
        return "-"
    if isinstance(values, list):
        return " / ".join("-" if v is None else f"{v:.{digits}f}" for v in values)
    return f"{values:.{digits}f}"


def _phase(run: dict, hold: float, reach: float) -> list[tuple[str, dict]]:
    """Each evaluation after the first at ``reach``, labelled ``collapse`` (below ``hold``) or
    ``held``."""
    out, reached = [], False
    for row in run["evals"]:
        if reached:
            out.append(("collapse" if row["success"] < hold else "held", row))
        reached |= row["success"] >= reach
    return out


def render_evals(payload: dict) -> str:
    """One row per run and evaluation: success, churn, action gap, Q against the return, TD errors
    and the replay's shares."""
    lines = [
        "| run | episode | updates | success (trainer) | eps | churn / update: joint, near goal "
        "| churn / update per robot | action gap near goal (median) | Q(s0) per robot | "
        "G0 per robot | Q - G on success steps | TD RMS near goal | TD RMS recent | "
        "replay success share (window) | near-goal share (window) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, run in payload["results"].items():
        for row in run["evals"]:
            c, q, rp = row["churn_per_update"], row["q"], row["replay"]
            lines.append(
                f"| {name} | {row['episode']} | {row['updates']} | {row['success']:.2f} "
                f"({_fmt(row['trainer_success'])}) | {row['epsilon']:.2f} | "
                f"{_fmt(c['churn'], 3)}, {_fmt(c['churn_near_goal'], 3)} | "
                f"{_fmt(c['robots'], 3)} | {_fmt(row['action_gap_median_near_goal'], 3)} | "
                f"{_fmt(q['q0'])} | {_fmt(q['return0'])} | "
                f"{_fmt(q['q_minus_return_success_steps'])} | "
                f"{_fmt(row['td_rms']['near_goal'], 3)} | {_fmt(row['td_rms']['recent'], 3)} | "
                f"{rp['success_share']:.3f} ({rp['window_success_share']:.3f}) | "
                f"{rp['near_goal_share']:.3f} ({rp['window_near_goal_share']:.3f}) |"
            )
    return "\n".join(lines)


def render(payload: dict) -> str:
    """The BENCHMARKS.md tables: held against collapsed evaluations, then the swap test and the
    failing episodes at each collapse (``render_evals`` has every evaluation)."""
    cell = payload["cell"]
    phase_rows: dict[str, list[dict]] = {"held": [], "collapse": []}
    swaps = [
        "| run | collapse at | success | last good at | robot put back (1 / 2) | all put back | "
        "churn / update per robot, interval before | "
        "failing episodes: stall near / move near / drift away / never near | "
        "robot within tol at end | action reversal rate | no-op share | "
        "end-effector motion mm/step |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, run in payload["results"].items():
        for label, row in _phase(run, cell["hold"], cell["reach"]):
            phase_rows[label].append(row)
            if label == "collapse" and "swap" in row:
                s, b = row["swap"], row["behaviour"]
                v = b.get("verdict", {})
                verdict = " / ".join(
                    str(v.get(k, 0))
                    for k in ("near_goal_stalls", "near_goal_moves", "drifts_away", "never_near")
                )
                swaps.append(
                    f"| {name} | {row['episode']} | {s['current']:.2f} | {s['good_episode']} | "
                    f"{_fmt(s['restored_robot'])} | {s['restored_all']:.2f} | "
                    f"{_fmt(row['churn_per_update']['robots'], 3)} | {verdict} | "
                    f"{_fmt(b.get('robot_within_tol_at_end'))} | "
                    f"{_fmt(b.get('robot_reversal_rate'))} | {_fmt(b.get('robot_noop_share'))} | "
                    f"{_fmt(b.get('robot_motion_mm_per_step'), 1)} |"
                )
    compare = [
        "| after first reach | evaluations | success | churn / update: joint, near goal | "
        "churn since last eval, near goal | mean abs dQ since last eval | action gap near goal | "
        "TD RMS near goal | TD RMS near goal, success transitions | replay success share | "
        "Q(s0) - G0 |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, rows in phase_rows.items():
        if not rows:
            continue

        def mean(get, rows=rows):
            values = [get(r) for r in rows]
            values = [np.mean(v) for v in values if v is not None]
            return float(np.mean(values)) if values else None

        compare.append(
            f"| {label} | {len(rows)} | {mean(lambda r: r['success']):.2f} | "
            f"{_fmt(mean(lambda r: r['churn_per_update']['churn']), 3)}, "
            f"{_fmt(mean(lambda r: r['churn_per_update']['churn_near_goal']), 3)} | "
            f"{_fmt(mean(lambda r: r.get('since_last_eval', {}).get('churn_near_goal')))} | "
            f"{_fmt(mean(lambda r: r.get('since_last_eval', {}).get('q_drift')), 3)} | "
            f"{_fmt(mean(lambda r: r['action_gap_median_near_goal']), 3)} | "
            f"{_fmt(mean(lambda r: r['td_rms']['near_goal']), 3)} | "
            f"{_fmt(mean(lambda r: r['td_rms']['near_goal_success']), 3)} | "
            f"{mean(lambda r: r['replay']['success_share']):.3f} | "
            f"{_fmt(mean(lambda r: np.subtract(r['q']['q0'], r['q']['return0'])), 3)} |"
        )
    return "\n\n".join("\n".join(t) for t in (compare, swaps))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cell", choices=sorted(CELLS), default="planar2")
    parser.add_argument("--env", default=None, help="replaces the cell's env= option")
    parser.add_argument(
        "--algo", choices=ALGOS, nargs="+", help="with --seeds, every pair (default DEFAULT_RUNS)"
    )
    parser.add_argument("--seeds", type=int, nargs="+", help="with --algo (default: 2 8 1)")
    parser.add_argument("--quick", action="store_true", help="smoke run: the first run, tiny")
    parser.add_argument(
        "--summary", action="store_true", help="print the results file's tables (and every eval)"
    )
    parser.add_argument("--runs", default="runs/collapse_diagnosis", help="run directories")
    parser.add_argument("--out-dir", default=None, help="results folder (benchmarks/results)")
    args = parser.parse_args(argv)
    if args.summary:
        payload = read_results(Path(args.out_dir or RESULTS_DIR) / "collapse_diagnosis.json")
        print(render(payload) + "\n\n" + render_evals(payload))
        return
    cell = CELLS[args.cell]
    jobs = list(DEFAULT_RUNS)
    if args.algo or args.seeds:
        jobs = [(a, s) for a in args.algo or ["da_rl"] for s in args.seeds or [2, 8, 1]]
    if args.quick:
        cell, jobs = quick_cell(cell), jobs[:1]
    results = {}
    for algo, seed in jobs:
        run_dir = Path(args.runs) / args.cell / algo / f"s{seed}"
        results[f"{algo} s{seed}"] = diagnose(cell, algo, seed, run_dir, args.env)
    settings = {
        "near_goal": NEAR_GOAL,
        "probe_random": PROBE_RANDOM,
        "probe_near_goal": PROBE_NEAR_GOAL,
        "oracle_epsilon": ORACLE_EPSILON,
        "tail_steps": TAIL_STEPS,
    }
    cell_info = {
        "name": args.cell,
        "env": args.env,
        "overrides": list(cell.overrides),
        "episodes": cell.episodes,
        "eval_every": cell.eval_every,
        "eval_episodes": cell.eval_episodes,
        "reach": cell.reach,
        "hold": cell.hold,
    }
    out = write_results(
        "collapse_diagnosis", results, out_dir=args.out_dir, cell=cell_info, settings=settings
    )
    print(render(read_results(out)))


if __name__ == "__main__":
    main()
