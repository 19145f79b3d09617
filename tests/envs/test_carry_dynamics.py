"""Kinematic-mode dynamics of CooperativeCarryEnv: the paper's
``q' = clip(q + Delta a Delta t + eps)``.

With ``noise_std=0`` and ``init_noise=0`` every episode starts at the arms' home joints, so joint
increments can be checked exactly. Rewards, success and end effectors are recomputed here from the
env's joints with a fresh ``MjData`` and hand-written formulas.
"""

from __future__ import annotations

import mujoco
import pytest
import torch
from torchrl.envs.utils import step_mdp

from marl_manip.envs import CarryKeys, CooperativeCarryEnv
from marl_manip.envs.rewards import object_rotation_angle

KEYS = CarryKeys()
INCREMENT_ATOL = 1e-12  # rad; float64 round-off of q + delta * dt - q
FK_ATOL = 1e-9  # m; same model, same joints, independent MjData
REWARD_ATOL = 1e-5  # float32 rewards vs float64 recomputation
NOISE_MEAN_TOL = 0.06  # |mean increment| / sigma; ~5.7 standard errors for 8960 samples
NOISE_STD_RTOL = 0.05  # |std / sigma - 1|; ~6.7 standard errors for 8960 samples
NOISE_CORR_TOL = 0.06  # |corr| of two agents' increments; ~4 standard errors for 4480 pairs

DELTA, DT = 0.5, 0.05  # non-default, so that both must enter the step size
STEP = DELTA * DT


def exact_env(num_envs: int, **kwargs) -> CooperativeCarryEnv:
    return CooperativeCarryEnv(
        num_envs=num_envs, seed=0, noise_std=0.0, init_noise=0.0, delta=DELTA, dt=DT, **kwargs
    )


def step(env: CooperativeCarryEnv, td, actions: torch.Tensor):
    """Apply ``actions [B, N]``; return ``(transition, next_root)``."""
    td.set(KEYS.action, actions)
    td = env.step(td)
    return td, step_mdp(td)


def expected_single_joint(index: int, num_joints: int) -> torch.Tensor:
    """Increment direction of a single_joint action, written out: 0 no-op, 1+2j: +j, 2+2j: -j."""
    out = torch.zeros(num_joints, dtype=torch.float64)
    if index > 0:
        out[(index - 1) // 2] = 1.0 if index % 2 == 1 else -1.0
    return out


@pytest.mark.parametrize(("robot", "num_joints"), [("planar3", 3), ("sawyer", 7)])
@pytest.mark.parametrize("agent", [0, 1])
def test_single_joint_action_moves_one_joint_by_delta_dt(robot, num_joints, agent):
    num_actions = 2 * num_joints + 1
    env = exact_env(num_actions, robot=robot)  # env b applies action b to `agent`
    td = env.reset()
    q0 = env.joints
    actions = torch.zeros(num_actions, env.n_agents, dtype=torch.int64)
    actions[:, agent] = torch.arange(num_actions)
    step(env, td, actions)
    dq = env.joints - q0  # [B, N, J]
    for b in range(num_actions):
        expected = expected_single_joint(b, num_joints) * STEP
        torch.testing.assert_close(
            dq[b, agent],
            expected,
            atol=INCREMENT_ATOL,
            rtol=0,
            msg=f"action {b} of agent {agent} moved {dq[b, agent].tolist()}, "
            f"expected {expected.tolist()}",
        )
        others = [k for k in range(env.n_agents) if k != agent]
        assert (dq[b, others] == 0).all(), f"no-op agents moved under action {b} of agent {agent}"


def test_factored_action_moves_its_joint_subset():
    env = exact_env(9, robot="planar3", actions="factored", action_joints=(0, 2))
    td = env.reset()
    q0 = env.joints
    actions = torch.zeros(9, 2, dtype=torch.int64)
    actions[:, 1] = torch.arange(9)
    step(env, td, actions)
    dq = env.joints - q0
    direction = {0: 0.0, 1: 1.0, 2: -1.0}  # base-3 digit -> direction (product order 0, +1, -1)
    for b in range(9):
        hi, lo = divmod(b, 3)
        expected = torch.tensor([direction[hi], 0.0, direction[lo]], dtype=torch.float64) * STEP
        torch.testing.assert_close(
            dq[b, 1],
            expected,
            atol=INCREMENT_ATOL,
            rtol=0,
            msg=f"factored action {b} moved {dq[b, 1].tolist()}",
        )
        assert (dq[b, 0] == 0).all(), "agent 0 took the no-op but moved"


def test_joint_limits_hold_when_driven_against_them():
    env = CooperativeCarryEnv(
        num_envs=2, seed=0, robot="planar3", noise_std=0.0, delta=2.0, horizon=200
    )
    model = env.model
    high = float(model.jnt_range[0, 1])  # arm0/joint0, read from the compiled MuJoCo model
    low = float(model.jnt_range[3, 0])  # arm1/joint0
    td = env.reset()
    actions = torch.tensor([[1, 2], [1, 2]])  # agent 0: +joint0, agent 1: -joint0
    trace = []
    for _ in range(60):  # 0.08 rad per step: ~4 steps to the upper limit, ~36 to the lower
        _, td = step(env, td, actions)
        trace.append(env.joints[:, :, 0])
    trace = torch.stack(trace)  # [T, B, N]
    assert (trace[..., 0] <= high).all(), f"arm0/joint0 exceeded its upper limit {high}"
    assert (trace[..., 1] >= low).all(), f"arm1/joint0 went below its lower limit {low}"
    assert (trace[-20:, :, 0] == high).all(), "arm0/joint0 should rest exactly at its upper limit"
    assert (trace[-20:, :, 1] == low).all(), "arm1/joint0 should rest exactly at its lower limit"


def test_joint_limits_hold_under_noise():
    env = CooperativeCarryEnv(
        num_envs=4, seed=1, robot="planar3", noise_std=0.05, delta=2.0, horizon=200
    )
    rng = torch.from_numpy(env.model.jnt_range.reshape(2, 3, 2))
    td = env.reset()
    actions = torch.tensor([[1, 2]]).expand(4, 2)
    for t in range(50):
        _, td = step(env, td, actions)
        q = env.joints
        assert ((q >= rng[..., 0]) & (q <= rng[..., 1])).all(), (
            f"a joint left its range at step {t}"
        )


def test_noise_statistics_of_noop_steps():
    sigma = 0.01
    env = CooperativeCarryEnv(num_envs=64, seed=3, noise_std=sigma)
    td = env.reset()
    increments = []
    for _ in range(10):
        q = env.joints
        _, td = step(env, td, torch.zeros(64, 2, dtype=torch.int64))
        increments.append(env.joints - q)
    inc = torch.stack(increments)  # [T, B, N, J], 8960 samples; home is > 1 rad from every limit
    mean, std = inc.mean().item(), inc.std().item()
    assert abs(mean) < NOISE_MEAN_TOL * sigma, f"no-op increments have mean {mean}, expected ~0"
    assert abs(std / sigma - 1) < NOISE_STD_RTOL, (
        f"no-op increments have std {std}, expected {sigma}"
    )
    corr = torch.corrcoef(torch.stack([inc[:, :, 0].flatten(), inc[:, :, 1].flatten()]))[
        0, 1
    ].item()
    assert abs(corr) < NOISE_CORR_TOL, f"the two agents' noise is correlated ({corr})"


def test_no_noise_and_noop_keeps_joints_fixed():
    env = CooperativeCarryEnv(num_envs=2, seed=0, noise_std=0.0)
    td = env.reset()
    q0 = env.joints
    for _ in range(3):
        _, td = step(env, td, torch.zeros(2, 2, dtype=torch.int64))
    assert torch.equal(env.joints, q0), "the no-op without noise must leave the joints unchanged"


def independent_end_effectors(env: CooperativeCarryEnv) -> torch.Tensor:
    """Forward kinematics of ``env.joints`` on a fresh ``MjData`` of the env's model:
    ``[B, N, 3]``."""
    model = env.model
    data = mujoco.MjData(model)
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(model.njnt)]
    out = torch.zeros(env.batch_size[0], env.n_agents, 3, dtype=torch.float64)
    for b in range(env.batch_size[0]):
        for k in range(env.n_agents):
            ids = [i for i, name in enumerate(names) if name.startswith(f"arm{k}/")]
            data.qpos[model.jnt_qposadr[ids]] = env.joints[b, k].numpy()
        mujoco.mj_kinematics(model, data)
        for k in range(env.n_agents):
            site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"arm{k}/end_effector")
            out[b, k] = torch.from_numpy(data.site_xpos[site].copy())
    return out


@pytest.mark.parametrize(
    "kw", [dict(), dict(robot="planar3", n_agents=3)], ids=["sawyer2", "planar3x3"]
)
def test_end_effectors_are_forward_kinematics_of_the_joints(kw):
    env = CooperativeCarryEnv(num_envs=3, seed=0, **kw)
    td = env.reset()
    for t in range(4):
        torch.testing.assert_close(
            env.end_effectors,
            independent_end_effectors(env),
            atol=FK_ATOL,
            rtol=0,
            msg=f"end effectors stale or wrong at step {t}",
        )
        td = step_mdp(env.rand_step(td))


def hand_rewards(
    ee: torch.Tensor, targets: torch.Tensor, reward: str, kappa: float
) -> torch.Tensor:
    """Eqs. (1)/(2) written out: ``ee, targets [B, N, 3] -> [B, N]`` (RS-1, kappa_k = kappa / N)."""
    n = ee.shape[1]
    d = (ee - targets).abs().sum(-1)  # [B, N]
    if n == 2:
        u, v = ee[:, 0] - ee[:, 1], targets[:, 0] - targets[:, 1]
        cos = (u * v).sum(-1) / (u.norm(dim=-1) * v.norm(dim=-1))
        a = torch.arccos(cos.clamp(-1, 1))
    else:
        a = object_rotation_angle(ee, targets)  # tested against SciPy rotations in test_rewards.py
    if reward == "rs1":
        return -d - kappa / n * a.unsqueeze(-1)
    return torch.cat(
        [-d.sum(-1, keepdim=True), (-kappa / (n - 1) * a).unsqueeze(-1).expand(-1, n - 1)], -1
    )


@pytest.mark.parametrize("reward", ["rs1", "rs2"])
@pytest.mark.parametrize(
    "kw", [dict(), dict(n_agents=3), dict(target="random")], ids=["n2", "n3", "random"]
)
def test_env_rewards_match_equations(reward, kw):
    kappa = 0.7
    env = CooperativeCarryEnv(num_envs=4, seed=0, reward=reward, kappa=kappa, **kw)
    td = env.reset()
    for t in range(3):
        td = env.rand_step(td)
        expected = hand_rewards(env.end_effectors, env.targets, reward, kappa)
        got = td["next", KEYS.reward].squeeze(-1).double()
        torch.testing.assert_close(
            got,
            expected,
            atol=REWARD_ATOL,
            rtol=0,
            msg=f"{reward} rewards at step {t} differ from the equations",
        )
        td = step_mdp(td)


def test_success_flag_matches_tolerances():
    from marl_manip.envs.oracle import JacobianOracle

    env = CooperativeCarryEnv(num_envs=8, seed=0)
    cfg, oracle = env.config, JacobianOracle(env)
    td = env.reset()
    seen = torch.zeros(2, dtype=torch.bool)  # saw (failure, success)
    for t in range(cfg.horizon):
        td = env.step(oracle(td))
        ee, targets = env.end_effectors, env.targets
        d = (ee - targets).abs().sum(-1)
        u, v = ee[:, 0] - ee[:, 1], targets[:, 0] - targets[:, 1]
        a = torch.arccos(((u * v).sum(-1) / (u.norm(dim=-1) * v.norm(dim=-1))).clamp(-1, 1))
        expected = (d <= cfg.pos_tol).all(-1) & (a <= cfg.ang_tol)
        got = td["next", KEYS.success].squeeze(-1)
        assert torch.equal(got, expected), (
            f"success at step {t}: {got.tolist()} vs {expected.tolist()}"
        )
        assert torch.equal(td["next", KEYS.terminated].squeeze(-1), got), "success must terminate"
        seen |= torch.stack([(~got).any(), got.any()])
        if td["next", KEYS.done].all():
            break
        td = step_mdp(td)
    assert seen.all(), "the trajectory should contain both unsuccessful and successful steps"


def test_truncation_at_horizon():
    horizon = 5
    env = CooperativeCarryEnv(num_envs=2, seed=0, noise_std=0.0, horizon=horizon)
    td = env.reset()
    for t in range(1, horizon + 1):
        tr, td = step(env, td, torch.zeros(2, 2, dtype=torch.int64))
        nxt = tr["next"]
        assert bool(nxt[KEYS.truncated].all()) == (t == horizon), f"truncated wrong at step {t}"
        assert not nxt[KEYS.terminated].any(), f"no-op from home must not terminate (step {t})"
        assert torch.equal(nxt[KEYS.done], nxt[KEYS.truncated]), (
            "done must be terminated | truncated"
        )


def test_random_targets_are_rigid_motions_of_home():
    # Targets are a rigid motion of the home grasp points, so the object keeps its length.
    env = CooperativeCarryEnv(num_envs=4, seed=0, target="random")
    env.reset()
    home = env.task.home_end_effectors
    span = (home[0] - home[1]).norm().item()
    spans = (env.targets[:, 0] - env.targets[:, 1]).norm(dim=-1)
    assert torch.allclose(spans, torch.full_like(spans, span), atol=1e-9), f"target spans {spans}"
    assert len({tuple(x) for x in env.targets.flatten(1).tolist()}) == 4, "random targets repeat"


def test_env_system_reward_same_for_rs1_and_rs2_when_kappas_sum_to_kappa():
    kappa, kappas = 0.6, (0.1, 0.5)
    gen = torch.Generator().manual_seed(0)
    actions = [torch.randint(15, (4, 2), generator=gen) for _ in range(5)]
    envs = [
        CooperativeCarryEnv(num_envs=4, seed=2, reward="rs1", kappa=kappa, kappas=kappas),
        CooperativeCarryEnv(num_envs=4, seed=2, reward="rs2", kappa=kappa),
    ]
    tds = [env.reset() for env in envs]
    for t, a in enumerate(actions):
        out = [step(env, td, a) for env, td in zip(envs, tds, strict=True)]
        tds = [o[1] for o in out]
        sys1, sys2 = (o[0]["next", KEYS.system_reward] for o in out)
        torch.testing.assert_close(
            sys1,
            sys2,
            atol=REWARD_ATOL,
            rtol=0,
            msg=f"RS-1 and RS-2 system rewards differ at step {t}",
        )
        r1 = out[0][0]["next", KEYS.reward]
        assert not torch.allclose(r1[:, 0], r1[:, 1]), "RS-1 with unequal kappas gave equal rewards"
