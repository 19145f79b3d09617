"""Shared setup for all tests.

Offscreen rendering in the test process is headless: ``MUJOCO_GL=egl`` (unless the environment
says otherwise) before any test module imports ``mujoco`` or ``dm_control``, which pick their
OpenGL backend when first imported. It has to be this top-level conftest: ``torchrl.collectors``
imports ``mujoco``, and the collector tests, collected before the env tests, import it first. The
package itself never sets it (``tests/test_host_environment.py``); the ``marl-manip`` command does,
as this file does for the tests.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # mujoco then sets PYOPENGL_PLATFORM to match


def pytest_collection_modifyitems(items):
    """Tests marked ``starts_first`` (the default run's longest) go first: under pytest-xdist the
    other processes run the rest of the suite beside them instead of waiting for them at the end."""
    items.sort(key=lambda item: item.get_closest_marker("starts_first") is None)
