"""The fused CPU step (marl_manip/envs/fused_step.py; in dynamic mode around the physics) gives the
torch step's rollouts: the same outputs, the same episode state to 1e-9, on every configuration it
runs; it is chosen where it can run and refused where it cannot; its outputs are fresh tensors
every step."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from marl_manip.envs import CarryKeys, CooperativeCarryEnv
from marl_manip.envs.fused_step import _forward_kinematics, supports
from marl_manip.envs.kinematics import ForwardKinematics

from .test_kinematics import generic_arm, mujoco_sites

KEYS = CarryKeys()
T = 20
INTERNALS = ("q", "ee", "targets", "command", "qvel")  # the float64 episode state


def rollout(backend: str, num_envs: int, fail: tuple[int, int] | None = None, **kw):
    """``T`` steps with partial resets (short horizon, loose tolerances: episodes end by success
    and by truncation): the stacked step TensorDicts and the episode state after every step.
    ``fail = (t, i)``: dynamic instance ``i`` diverges at step ``t``."""
    kw = {"horizon": 7, "pos_tol": 0.2, "ang_tol": 0.5, **kw}
    env = CooperativeCarryEnv(num_envs=num_envs, seed=3, step_backend=backend, **kw)
    assert env.step_backend == backend
    gen = torch.Generator().manual_seed(1)
    td, steps, states = env.reset(), [], []
    for t in range(T):
        if fail is not None and t == fail[0]:
            env.physics.datas[fail[1]].qvel[:] = float("nan")
        actions = torch.randint(env.num_actions, (num_envs, env.n_agents), generator=gen)
        td.set(KEYS.action, actions)
        tr, td = env.step_and_maybe_reset(td)
        steps.append(tr.clone())
        states.append(env.get_episode_state())
    return torch.stack(steps, 0), states


CONFIGS = [
    dict(num_envs=2, target="random"),
    dict(num_envs=64, target="random"),
    dict(num_envs=64, reward="rs2", target="random", ang_tol=0.1),  # the angle decides success
    dict(num_envs=9, robot="planar3", reward="rs2", pos_tol=0.1, ang_tol=0.3),
    dict(num_envs=5, observation="servo", noise_std=0.0),
    dict(num_envs=5, actions="factored", action_joints=(0, 3), kappas=(0.15, 0.05)),
    # Dynamic mode: the servo references, the measured joints (and velocities) and the outputs;
    # a failed instance (forced in `rollout`) keeps its joints, is truncated and never succeeds.
    dict(num_envs=6, dynamics="dynamic", physics_threads=2, fail=(4, 1), pos_tol=0.3, ang_tol=0.8),
    dict(
        num_envs=4,
        dynamics="dynamic",
        robot="planar3",
        target="random",
        reward="rs2",
        observation="servo",
        fail=(2, 3),
        pos_tol=0.1,
        ang_tol=0.3,
    ),
]


@pytest.mark.parametrize("kw", CONFIGS, ids=str)
def test_agrees_with_the_torch_step(kw):
    torch_steps, torch_states = rollout("torch", **kw)
    fused_steps, fused_states = rollout("fused", **kw)
    assert set(fused_steps.keys(True, True)) == set(torch_steps.keys(True, True))
    done = torch_steps["next", KEYS.done]
    assert done.any() and not done.all(), "the rollout never (or always) ended an episode"
    assert torch_steps["next", KEYS.success].any(), "no success: the success path went untested"
    if "fail" in kw:
        assert torch_steps["next", KEYS.physics_failure].any(), "the forced failure did not fail"
    for key in torch_steps.keys(True, True):
        a, b = torch_steps[key], fused_steps[key]
        assert a.dtype == b.dtype and a.shape == b.shape, f"{key}: {b.dtype} {b.shape}"
        if a.dtype == torch.bool or not a.dtype.is_floating_point:
            assert torch.equal(a, b), f"{key} differs between the torch and the fused step"
        else:  # float32 outputs of float64 numbers that agree to ~1e-16: an ulp at most
            assert torch.allclose(a, b, rtol=1e-6, atol=1e-7), f"{key} differs"
    for t, (a, b) in enumerate(zip(torch_states, fused_states, strict=True)):
        for name in INTERNALS:
            err = (a[name] - b[name]).abs().max()
            assert err < 1e-9, f"step {t}: the episode's {name} differs by {err:.1e}"
        assert torch.equal(a["steps"], b["steps"]) and torch.equal(
            a["generator"], b["generator"]
        ), f"step {t}: step counters or generator state differ"


def test_auto_picks_the_fused_step_where_it_runs():
    assert CooperativeCarryEnv(num_envs=2).step_backend == "fused"
    assert CooperativeCarryEnv(num_envs=2, robot="planar3", n_agents=3).step_backend == "torch"
    dynamic = CooperativeCarryEnv(num_envs=2, robot="planar3", dynamics="dynamic")
    assert dynamic.step_backend == "fused"
    dynamic.close()


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        (dict(n_agents=3), r"step_backend='fused' cannot run this env: n_agents is 3, not 2"),
        (
            dict(n_agents=3, dynamics="dynamic"),
            r"step_backend='fused' cannot run this env: n_agents is 3, not 2",
        ),
    ],
    ids=["3 arms", "3 arms dynamic"],
)
def test_fused_is_refused_where_it_cannot_run(kw, match):
    with pytest.raises(ValueError, match=match):
        CooperativeCarryEnv(num_envs=2, robot="planar3", step_backend="fused", **kw)


def test_other_devices_get_the_torch_step():
    # CUDA envs are tested where a GPU is; here the rule itself: no fused step off the CPU.
    task = CooperativeCarryEnv(num_envs=1).task
    assert supports(task, torch.device("cpu")) is None
    assert supports(task, torch.device("cuda")) == "the env's device is cuda, not the CPU"


def test_unknown_step_backend_names_the_choices():
    with pytest.raises(ValueError, match=r"unknown step_backend 'numba'; expected one of"):
        CooperativeCarryEnv(num_envs=2, step_backend="numba")


def test_every_step_returns_fresh_tensors():
    # A rollout keeps every step's outputs: the next step must not write into them.
    env = CooperativeCarryEnv(num_envs=4, seed=0, target="random")
    td = env.reset()
    td.set(KEYS.action, torch.ones(4, 2, dtype=torch.int64))
    first = env.step(td)["next"]
    kept = first.clone()
    td.set(KEYS.action, torch.full((4, 2), 3, dtype=torch.int64))
    second = env.step(td)["next"]
    assert (first == kept).all(), "the second step overwrote the first step's outputs"
    assert not torch.equal(first[KEYS.state], second[KEYS.state])


@pytest.mark.parametrize("batch", [1, 7, 64])
def test_kernel_forward_kinematics_on_slides_references_and_permuted_joints(batch):
    # No carry robot has a slide joint (the kernel's q P v term) or permuted joint columns: the
    # kernel alone on the generic arm, against mj_kinematics and the torch module.
    model, sites, qpos_adr = generic_arm()
    order = np.array([2, 0, 3, 1])
    fk = ForwardKinematics(model, sites, qpos_adr[order])
    assert fk.tip_terms.shape[1] == 12, "the generic arm lost its slide joint"
    gen = torch.Generator().manual_seed(3)
    q = 4 * torch.rand((batch, 1, 4), generator=gen, dtype=torch.float64) - 2
    angles = q.numpy()[:, 0, fk.link_columns[:, 0]].T  # [L, B]
    trig = np.stack([np.sin(angles), np.cos(angles)], 1)[:, None]  # [L, N, 2, B]
    ee = np.empty((1, 3, batch))
    scratch = np.empty((fk.tip_terms.shape[1], batch))
    _forward_kinematics(
        q.numpy(), trig, fk.link_weights, fk.tip_terms, fk.link_columns, scratch, ee
    )
    ee = ee.transpose(2, 0, 1)  # [B, N, 3]
    ref = np.zeros_like(q.numpy())
    ref[..., order] = q.numpy()  # the same configurations in qpos order
    err = np.abs(ee - mujoco_sites(model, sites, qpos_adr, ref)).max()
    assert err < 1e-9, f"the kernel's forward kinematics is {err:.2e} m off mj_kinematics"
    assert np.abs(ee - fk(q).numpy()).max() < 1e-9, "the kernel and the torch module disagree"
