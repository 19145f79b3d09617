"""Record rollouts of a :class:`~marl_manip.envs.CooperativeCarryEnv` as mp4 or gif.

Headless rendering needs an offscreen OpenGL backend chosen before mujoco is imported:
``MUJOCO_GL=egl`` (Mesa on CPU, the GPU driver where there is one) or ``MUJOCO_GL=osmesa``
(``apt-get install libosmesa6``). The ``marl-manip`` command sets ``egl`` when it is unset; the
package leaves the variable to its user.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
from tensordict import TensorDictBase
from torchrl.envs.utils import step_mdp

from marl_manip.envs.carry_env import KEYS, CooperativeCarryEnv

__all__ = ["VIDEO_SUFFIXES", "rollout_frames", "write_video", "record_rollout"]

VIDEO_SUFFIXES = (".mp4", ".gif")


def rollout_frames(
    env: CooperativeCarryEnv,
    policy: Callable[[TensorDictBase], TensorDictBase] | None = None,
    max_steps: int | None = None,
    *,
    env_index: int = 0,
    height: int = 240,
    width: int = 320,
) -> list[np.ndarray]:
    """Frames ``uint8 [H, W, 3]`` of one episode of instance ``env_index`` (``policy=None``:
    random), from the reset to its first ``done`` or ``max_steps`` (default: the horizon)."""
    td = env.reset()
    frames = [env.render(env_index, height=height, width=width)]
    for _ in range(max_steps or env.config.horizon):
        td = policy(td) if policy is not None else env.rand_action(td)
        td = env.step(td)
        frames.append(env.render(env_index, height=height, width=width))
        if bool(td["next", KEYS.done][env_index]):
            break
        td = step_mdp(td)
    return frames


def write_video(frames: Sequence[np.ndarray], path: str | Path, fps: int = 25) -> Path:
    """Write ``frames`` (each ``uint8 [H, W, 3]``) to ``path`` (``.mp4`` via ffmpeg or ``.gif``)."""
    path = Path(path)
    if path.suffix not in VIDEO_SUFFIXES:
        raise ValueError(f"video path must end in one of {VIDEO_SUFFIXES}, got {str(path)!r}")
    if len(frames) == 0:
        raise ValueError("no frames to write")
    shapes = {np.shape(f) for f in frames}
    if len(shapes) != 1 or len(next(iter(shapes))) != 3 or next(iter(shapes))[-1] != 3:
        raise ValueError(f"frames must all be [H, W, 3]; got shapes {sorted(shapes)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".gif":
        imageio.mimsave(
            path, [np.asarray(f, dtype=np.uint8) for f in frames], duration=1.0 / fps, loop=0
        )
    else:
        # macro_block_size=1: keep odd frame sizes as they are instead of resizing them.
        imageio.mimsave(
            path, [np.asarray(f, dtype=np.uint8) for f in frames], fps=fps, macro_block_size=1
        )
    return path


def record_rollout(
    env: CooperativeCarryEnv,
    path: str | Path,
    policy: Callable[[TensorDictBase], TensorDictBase] | None = None,
    *,
    max_steps: int | None = None,
    fps: int | None = None,
) -> Path:
    """Render one episode (see :func:`rollout_frames`) and write it to ``path``."""
    frames = rollout_frames(env, policy, max_steps)
    return write_video(frames, path, fps or env.metadata["render_fps"])
