"""Torch's thread count around a dynamic env: the env's torch ops run on the calling thread, the
caller's count comes back after every reset and step, and the numbers are those the caller's
count gives."""

from __future__ import annotations

import contextlib

import pytest
import torch
from torchrl.envs.utils import step_mdp

from marl_manip.envs import CarryKeys, CooperativeCarryEnv
from marl_manip.envs.torch_threads import torch_threads

KEYS = CarryKeys()
CALLER = 2  # a caller's torch thread count other than the env's one


@pytest.fixture
def caller_threads():
    saved = torch.get_num_threads()
    torch.set_num_threads(CALLER)
    yield CALLER
    torch.set_num_threads(saved)


def test_torch_threads_sets_the_count_and_restores_the_callers(caller_threads):
    with torch_threads(1):
        assert torch.get_num_threads() == 1, "the block does not run at the count asked for"
    assert torch.get_num_threads() == caller_threads, "the caller's count was not restored"
    with pytest.raises(RuntimeError, match="inside"), torch_threads(1):
        raise RuntimeError("inside")
    assert torch.get_num_threads() == caller_threads, "an exception kept the block's count"


@pytest.mark.parametrize("n", [0, -1, 1.0, True, "1"])
def test_torch_threads_refuses_a_count_that_is_not_a_positive_int(n):
    with pytest.raises(ValueError, match=f"int >= 1, got {n!r}"), torch_threads(n):
        pass


def _rollout(env, steps: int = 3):
    """Every step's output of ``steps`` steps of fixed actions after a reset."""
    actions = torch.arange(env.n_agents).expand(env.batch_size[0], -1) % env.num_actions
    td, outs = env.reset(), []
    for _ in range(steps):
        td.set(KEYS.action, actions)
        out = env.step(td)
        outs.append(out["next"].clone())
        td = step_mdp(out)
    return outs


@pytest.mark.parametrize("step_backend", ["fused", "torch"])
def test_dynamic_env_steps_on_one_torch_thread_and_gives_the_callers_back(
    caller_threads, step_backend
):
    env = CooperativeCarryEnv(num_envs=2, seed=0, dynamics="dynamic", step_backend=step_backend)
    seen = []
    step_servos = env.physics.step_servos

    def spy(*args, **kwargs):  # the physics as it is, with torch's count at the call noted
        seen.append(torch.get_num_threads())
        return step_servos(*args, **kwargs)

    env.physics.step_servos = spy
    _rollout(env)
    env.close()
    assert seen and set(seen) == {1}, f"the env's step ran at torch thread counts {set(seen)}"
    assert torch.get_num_threads() == caller_threads, "the env kept torch at its own count"


def test_kinematic_env_leaves_the_callers_count(caller_threads):
    env = CooperativeCarryEnv(num_envs=2, seed=0)
    with env._own_torch_threads():
        assert torch.get_num_threads() == caller_threads, "a kinematic env changed the count"


@pytest.mark.parametrize("step_backend", ["fused", "torch"])
def test_one_torch_thread_gives_the_numbers_of_the_callers_count(caller_threads, step_backend):
    """The env's rollout is bit for bit the one its torch ops give at the caller's count."""
    runs = []
    for own in (True, False):
        env = CooperativeCarryEnv(
            num_envs=64, seed=0, dynamics="dynamic", step_backend=step_backend
        )
        if not own:  # the same env, its torch ops at the caller's count
            env._own_torch_threads = contextlib.nullcontext
        runs.append(_rollout(env, steps=2))
        env.close()
    for step, (ours, callers) in enumerate(zip(*runs, strict=True)):
        assert (ours == callers).all(), f"step {step}: the outputs differ from the caller's count"
