"""Partial resets of CooperativeCarryEnv through TorchRL's ``"_reset"`` masks, and auto-reset in
rollouts.

Step counters are private, so they are observed through truncation: with ``horizon = H``, an env
whose counter was reset after ``s`` steps truncates ``s`` steps later than one that was not.
"""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import step_mdp

from marl_manip.envs import CarryKeys, CooperativeCarryEnv

KEYS = CarryKeys()
B, H = 4, 5
RESET = torch.tensor([True, False, True, False])


def noop(env):
    return torch.zeros(env.batch_size[0], env.n_agents, dtype=torch.int64)


def advance(env, td, steps: int):
    """``steps`` no-op steps; returns the last transition and the next root."""
    tr = None
    for _ in range(steps):
        td.set(KEYS.action, noop(env))
        tr = env.step(td)
        td = step_mdp(tr)
    return tr, td


def reset_td(env, td, where: str):
    """Set a partial-reset mask at the root (``[B, 1]``) or in the group (``[B, N, 1]``)."""
    if where == "root":
        td.set(KEYS.reset, RESET.unsqueeze(-1))
    else:
        td.set((KEYS.group, KEYS.reset), RESET.view(B, 1, 1).expand(B, env.n_agents, 1).clone())
    return td


def reset_unmasked(env, td):
    """Reset the envs that just truncated (the unmasked ones), as a collector would."""
    td.set(KEYS.reset, (~RESET).unsqueeze(-1))
    return env.reset(td)


@pytest.mark.parametrize("dynamics", ["kinematic", "dynamic"])
@pytest.mark.parametrize("where", ["root", "group"])
def test_partial_reset_only_touches_masked_envs(where, dynamics):
    env = CooperativeCarryEnv(num_envs=B, seed=0, horizon=H, target="random", dynamics=dynamics)
    _, td = advance(env, env.reset(), 3)
    q_before, targets_before = env.joints, env.targets
    obs_before = td[KEYS.observation].clone()
    out = env.reset(reset_td(env, td, where))
    q_after, targets_after = env.joints, env.targets
    keep = ~RESET
    assert torch.equal(q_after[keep], q_before[keep]), "envs outside the mask lost their joints"
    assert torch.equal(targets_after[keep], targets_before[keep]), (
        "envs outside the mask got new targets"
    )
    assert torch.equal(out[KEYS.observation][keep], obs_before[keep]), (
        "unmasked observations changed"
    )
    assert (q_after[RESET] != q_before[RESET]).any(-1).any(-1).all(), (
        "masked envs kept their joints"
    )
    assert (targets_after[RESET] != targets_before[RESET]).any(-1).any(-1).all(), (
        "masked envs kept targets"
    )
    # Step counters: unmasked envs are at 3 and truncate 2 steps later; masked ones at 0 and need 5.
    tr, td = advance(env, out, H - 3)
    assert torch.equal(tr["next", KEYS.truncated].squeeze(-1), keep), (
        "step counters of unmasked envs reset"
    )
    tr, _ = advance(env, reset_unmasked(env, td), 3)
    assert torch.equal(tr["next", KEYS.truncated].squeeze(-1), RESET), (
        "masked envs' counters not reset"
    )


def test_reset_without_mask_resets_everything():
    env = CooperativeCarryEnv(num_envs=B, seed=0, horizon=H)
    advance(env, env.reset(), 3)
    q_before = env.joints
    env.reset()
    assert (env.joints != q_before).any(-1).any(-1).all(), "a full reset must resample every env"
    tr, _ = advance(env, env.reset(), H)
    assert tr["next", KEYS.truncated].all(), "after a full reset every env truncates at the horizon"


def test_rollout_auto_resets_finished_envs():
    horizon, steps = 3, 8
    env = CooperativeCarryEnv(num_envs=2, seed=0, horizon=horizon)
    ro = env.rollout(steps, break_when_any_done=False)
    assert ro.batch_size == (2, steps), f"rollout batch {tuple(ro.batch_size)}"
    truncated = ro["next", KEYS.truncated][..., 0]  # [B, T]
    expected = torch.tensor([(t + 1) % horizon == 0 for t in range(steps)]).expand(2, steps)
    assert torch.equal(truncated, expected), f"truncation pattern {truncated.tolist()}"
    # The step after a truncation starts from a fresh reset, not from the truncated state.
    for t in (horizon, 2 * horizon):
        assert not torch.equal(ro[:, t][KEYS.state], ro[:, t - 1]["next", KEYS.state]), (
            f"step {t} continues the finished episode instead of a new one"
        )
        assert not ro[:, t][KEYS.done].any(), (
            f"done still set at the first step of a new episode ({t})"
        )
    for t in (1, 2, 4):
        torch.testing.assert_close(
            ro[:, t][KEYS.state],
            ro[:, t - 1]["next", KEYS.state],
            msg=f"state not carried over inside an episode (step {t})",
        )


def test_rollout_stops_at_first_done_by_default():
    env = CooperativeCarryEnv(num_envs=2, seed=0, horizon=3)
    ro = env.rollout(10)
    assert ro.batch_size == (2, 3), f"break_when_any_done rollout has batch {tuple(ro.batch_size)}"


@pytest.mark.parametrize("where", ["root", "group"])
def test_partial_resets_do_not_depend_on_type_checks(where):
    # Without run_type_checks the env skips EnvBase's done completion and done-after-reset check
    # (its reset writes every done entry, all False) and keeps only the merge into the input.
    results = []
    for checks in (True, False):
        env = CooperativeCarryEnv(num_envs=B, seed=2, horizon=H, target="random")
        env.run_type_checks = checks
        _, td = advance(env, env.reset(), 3)
        td.set(KEYS.action, noop(env))  # a key the reset output lacks: the merge keeps it
        reset_td(env, td, where)
        results.append(env.reset(td))
    checked, unchecked = results
    assert set(unchecked.keys(True, True)) == set(checked.keys(True, True))
    for key in checked.keys(True, True):
        assert torch.equal(unchecked[key], checked[key]), f"{key} differs without type checks"
