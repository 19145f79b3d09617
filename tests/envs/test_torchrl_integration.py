"""CooperativeCarryEnv inside TorchRL's machinery: ParallelEnv workers, a Collector, transforms."""

from __future__ import annotations

import functools

import torch
from torchrl.collectors import Collector
from torchrl.envs import ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.transforms import RewardSum, StepCounter
from torchrl.envs.utils import RandomPolicy, check_env_specs

from marl_manip.envs import CarryKeys, CooperativeCarryEnv

KEYS = CarryKeys()
B, N, OBS, STATE = 2, 2, 14, 12  # planar3: state 2 * (3 + 3), observation state + one-hot
make_env = functools.partial(CooperativeCarryEnv, num_envs=B, robot="planar3", seed=0, horizon=4)


def test_parallel_env_rollout():
    env = ParallelEnv(2, make_env)
    try:
        ro = env.rollout(5, break_when_any_done=False)
    finally:
        env.close()
    assert ro.batch_size == (2, B, 5), f"rollout batch {tuple(ro.batch_size)}"
    assert ro["next", KEYS.reward].shape == (2, B, 5, N, 1)
    assert ro[KEYS.observation].shape == (2, B, 5, N, OBS)
    assert ro["next", KEYS.done].shape == (2, B, 5, 1)
    truncated = ro["next", KEYS.truncated][..., 0]  # [workers, B, T]
    assert truncated[:, :, 3].all() and not truncated[:, :, :3].any(), (
        "horizon 4 must truncate step 4"
    )
    torch.testing.assert_close(ro["next", KEYS.system_reward], ro["next", KEYS.reward].sum(-2))


def test_serial_env_passes_check_env_specs():
    env = SerialEnv(2, make_env)
    check_env_specs(env, seed=0)
    env.close()


def test_collector_with_random_policy():
    env = make_env()
    collector = Collector(
        env, RandomPolicy(env.full_action_spec), frames_per_batch=8, total_frames=16
    )
    batches = []
    try:
        for batch in collector:
            batches.append(batch.clone())
    finally:
        collector.shutdown()
    assert len(batches) == 2, f"16 frames in batches of 8 should give 2 batches, got {len(batches)}"
    for batch in batches:
        assert batch.batch_size == (B, 4), f"collector batch {tuple(batch.batch_size)}"
        for key in (
            KEYS.observation,
            KEYS.action,
            ("next", KEYS.reward),
            ("next", KEYS.done),
            ("next", KEYS.terminated),
            ("next", KEYS.truncated),
            ("next", KEYS.success),
            ("next", KEYS.system_reward),
            ("next", KEYS.state),
            ("collector", "traj_ids"),
        ):
            assert key in batch.keys(True), f"collector batch lacks {key}"
        actions = batch[KEYS.action]
        assert actions.shape == (B, 4, N) and ((actions >= 0) & (actions < 7)).all()
    # With horizon 4, each batch of 4 steps per env is one full episode: new trajectory ids each
    # time.
    ids = torch.stack([b["collector", "traj_ids"] for b in batches])  # [2, B, 4]
    assert (ids[0] != ids[1]).all(), "the second batch should continue with new episodes"


def test_collector_with_default_policy():
    env = make_env()
    collector = Collector(env, None, frames_per_batch=4, total_frames=4)
    try:
        batch = next(iter(collector))
    finally:
        collector.shutdown()
    assert batch.batch_size == (B, 2) and KEYS.action in batch.keys(True)


def test_transformed_env_step_counter_and_reward_sum():
    env = TransformedEnv(
        make_env(),
        RewardSum(
            in_keys=[KEYS.reward], out_keys=[(KEYS.group, "episode_reward")], reset_keys=["_reset"]
        ),
    )
    env.append_transform(StepCounter(max_steps=10))
    ro = env.rollout(4)
    summed = ro["next", KEYS.group, "episode_reward"][:, -1]  # [B, N, 1]
    torch.testing.assert_close(summed, ro["next", KEYS.reward].sum(1), msg="RewardSum disagrees")
    assert ro["next", "step_count"][:, -1].flatten().tolist() == [4, 4], "StepCounter wrong"
