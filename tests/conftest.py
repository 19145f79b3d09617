"""Shared setup for all tests.

Importing :mod:`marl_manip` first sets ``MUJOCO_GL=egl`` (the package default) before any test
module imports ``mujoco`` or ``dm_control``, so offscreen rendering picks the headless backend. It
has to be this top-level conftest: ``torchrl.collectors`` imports ``mujoco`` (which then picks
GLFW), and the collector tests, collected before the env tests, import it first.
"""

import marl_manip  # noqa: F401  (sets MUJOCO_GL before dm_control is imported)
