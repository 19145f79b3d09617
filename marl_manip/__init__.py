"""marl-manip: cooperative multi-robot object manipulation with distributed multi-agent Q-learning.

Subpackages: ``envs`` (the dm_control task and its TorchRL env), ``nash`` (batched equilibrium
solvers), ``losses`` (``IndependentQLoss``, ``NashQLoss``), ``modules`` (Q networks, equilibrium
policies), ``collectors``, ``trainers``.
"""

import os

# Headless by default: MuJoCo and dm_control pick their OpenGL backend when first imported.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
# No network here and for most users' workers: wandb runs offline unless told otherwise.
os.environ.setdefault("WANDB_MODE", "offline")

__version__ = "0.1.0"
