"""`get_episode_state` / `set_episode_state`: an env given another's state steps as that one."""

from __future__ import annotations

import pytest
import torch

from marl_manip.envs import CooperativeCarryEnv


def _actions(env: CooperativeCarryEnv, steps: int) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(3)
    return [torch.randint(env.num_actions, (4, env.n_agents), generator=g) for _ in range(steps)]


def _play(env: CooperativeCarryEnv, td, actions) -> list:
    out = []
    for a in actions:
        td["agents", "action"] = a
        td = env.step_and_maybe_reset(td)[1]  # resets finished instances: the generator is used
        out.append(td.clone())
    return out


@pytest.mark.parametrize("dynamics", ["kinematic", "dynamic"])
def test_restored_env_repeats_the_original_bit_for_bit(dynamics):
    kwargs = dict(robot="planar3", dynamics=dynamics, horizon=5)
    env = CooperativeCarryEnv(num_envs=4, seed=1, **kwargs)
    td = _play(env, env.reset(), _actions(env, 7))[-1]  # mid-episode, after a reset
    state = env.get_episode_state()
    later = _play(env, td.clone(), _actions(env, 9))
    other = CooperativeCarryEnv(num_envs=4, seed=99, **kwargs)
    other.reset()
    other.set_episode_state(state)
    again = _play(other, td.clone(), _actions(other, 9))
    for want, got in zip(later, again, strict=True):
        assert (want == got).all(), "the restored env diverged"
    assert not (later[0]["agents", "observation"] == td["agents", "observation"]).all()


def test_state_of_another_batch_size_is_refused():
    state = CooperativeCarryEnv(num_envs=2, robot="planar3", seed=0).get_episode_state()
    with pytest.raises(ValueError, match=r"does not fit this env; expected q \(3,"):
        CooperativeCarryEnv(num_envs=3, robot="planar3", seed=0).set_episode_state(state)
