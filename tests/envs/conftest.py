"""Shared setup for the env tests.

Importing :mod:`marl_manip` first sets ``MUJOCO_GL=egl`` (the package default) before any test module
imports ``mujoco`` or ``dm_control``, so offscreen rendering picks the headless backend.
"""

import marl_manip  # noqa: F401  (sets MUJOCO_GL before dm_control is imported)
