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


def pytest_configure(config):
    """Each pytest-xdist process runs torch on its share of the cores (at least one): torch's
    default, a thread per core in every process, oversubscribes the cores, and its threads then
    spin waiting for each other (a small test several times slower). A test that needs another
    count sets it and restores this one."""
    workers = os.environ.get("PYTEST_XDIST_WORKER_COUNT")
    if workers:
        import torch

        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        torch.set_num_threads(max(1, (cores or 1) // int(workers)))


def pytest_collection_modifyitems(items):
    """Tests marked ``starts_first`` (the default run's longest) go first: under pytest-xdist the
    other processes run the rest of the suite beside them instead of waiting for them at the end."""
    items.sort(key=lambda item: item.get_closest_marker("starts_first") is None)
