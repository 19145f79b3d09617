"""Offscreen frames of CooperativeCarryEnv (MUJOCO_GL=egl, set by the tests' conftest) and the
video writer."""

from __future__ import annotations

import imageio.v2 as imageio
import numpy as np
import pytest
import torch
from torchrl.envs.utils import step_mdp

from marl_manip.envs import CarryKeys, CooperativeCarryEnv
from marl_manip.envs.oracle import JacobianOracle
from marl_manip.envs.rendering import record_rollout, rollout_frames, write_video

KEYS = CarryKeys()
MIN_PIXEL_STD = 5.0  # grey levels; a blank or single-colour frame has ~0
MIN_CHANGED_PIXELS = 100  # pixels that must differ once the arms have moved


@pytest.fixture(scope="module")
def env():
    env = CooperativeCarryEnv(num_envs=2, seed=0, robot="planar3", noise_std=0.0)
    yield env
    env.close()


def test_frame_is_not_blank(env):
    env.reset()
    frame = env.render()
    assert frame.shape == (240, 320, 3), f"frame shape {frame.shape}"
    assert frame.dtype == np.uint8
    assert frame.std() > MIN_PIXEL_STD, f"frame looks blank (pixel std {frame.std():.2f})"
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 10, "frame has almost no distinct colours"


def test_frame_changes_when_the_arms_move(env):
    td = env.reset()
    before = env.render()
    oracle = JacobianOracle(env)
    for _ in range(6):
        td = step_mdp(env.step(oracle(td)))
    after = env.render()
    changed = int((np.abs(after.astype(int) - before.astype(int)).sum(-1) > 0).sum())
    assert changed > MIN_CHANGED_PIXELS, f"only {changed} pixels changed after the arms moved"


def test_frame_is_deterministic_for_a_fixed_state(env):
    env.reset()
    assert np.array_equal(env.render(), env.render()), "two renders of one state differ"


def test_render_size_and_instance(env):
    env.reset()
    small = env.render(1, height=64, width=96)
    assert small.shape == (64, 96, 3), f"custom-size frame shape {small.shape}"
    assert env.render().shape == (240, 320, 3), "the default size must come back after a custom one"


def test_dynamic_mode_renders():
    env = CooperativeCarryEnv(num_envs=1, seed=0, dynamics="dynamic")
    env.reset()
    frame = env.render()
    assert frame.shape == (240, 320, 3) and frame.std() > MIN_PIXEL_STD, "dynamic-mode frame blank"
    env.close()


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_write_video_writes_readable_file(tmp_path, suffix):
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(5)]
    path = write_video(frames, tmp_path / "sub" / f"clip{suffix}", fps=10)
    assert path.exists() and path.stat().st_size > 0, f"{path} missing or empty"
    read = imageio.mimread(path)
    assert len(read) == 5, f"{suffix} holds {len(read)} frames, wrote 5"
    assert read[0].shape[:2] == (48, 64), f"{suffix} frame size {read[0].shape}"


def test_rollout_frames_and_record(tmp_path, env):
    torch.manual_seed(0)
    frames = rollout_frames(env, None, max_steps=4, height=48, width=64)  # random: no early success
    assert len(frames) == 5, f"reset + 4 steps should give 5 frames, got {len(frames)}"
    assert all(f.shape == (48, 64, 3) for f in frames)
    path = record_rollout(env, tmp_path / "episode.gif", max_steps=3)
    assert path.stat().st_size > 0, "record_rollout wrote an empty file"


@pytest.mark.parametrize(
    ("frames", "name", "match"),
    [
        ([np.zeros((8, 8, 3), np.uint8)], "clip.avi", r"\.mp4.*\.gif.*clip\.avi"),
        ([], "clip.gif", "no frames"),
        (
            [np.zeros((8, 8, 3), np.uint8), np.zeros((8, 9, 3), np.uint8)],
            "clip.gif",
            r"\(8, 8, 3\).*\(8, 9, 3\)",
        ),
        ([np.zeros((8, 8), np.uint8)], "clip.gif", r"\[H, W, 3\].*\(8, 8\)"),
    ],
    ids=["suffix", "empty", "mixed-sizes", "greyscale"],
)
def test_write_video_rejects_bad_input(tmp_path, frames, name, match):
    with pytest.raises(ValueError, match=match):
        write_video(frames, tmp_path / name)


def test_target_markers_are_drawn():
    # Same joints (home, no noise), different random targets: only the markers differ.
    env = CooperativeCarryEnv(num_envs=2, seed=0, robot="planar3", target="random", init_noise=0.0)
    env.reset()
    assert torch.equal(env.joints[0], env.joints[1]) and not torch.equal(
        env.targets[0], env.targets[1]
    )
    a, b = env.render(0), env.render(1)
    changed = int((np.abs(a.astype(int) - b.astype(int)).sum(-1) > 0).sum())
    assert changed > MIN_CHANGED_PIXELS, f"moving the targets changed only {changed} pixels"
    env.close()
