"""Importing marl_manip leaves its host's environment alone: no module of the package writes to
``os.environ`` (dm_control reads ``MUJOCO_GL``, it never sets it; so do we)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# In a fresh interpreter: record every write to os.environ with the file that made it (the first
# frame outside os.py and the mapping ABCs, e.g. marl_manip/__init__.py for a setdefault), import
# every module of the package, and report the writes and the keys that changed.
_PROBE = r"""
import importlib, json, os, pkgutil, sys

writes = []
_setitem = os._Environ.__setitem__

def recording_setitem(self, key, value):
    frame = sys._getframe(1)
    while frame.f_globals.get("__name__") in ("os", "_collections_abc"):
        frame = frame.f_back
    writes.append((key, frame.f_code.co_filename))
    _setitem(self, key, value)

os._Environ.__setitem__ = recording_setitem
before = dict(os.environ)
import marl_manip
modules = [m.name for m in pkgutil.walk_packages(marl_manip.__path__, "marl_manip.")]
for name in modules:
    importlib.import_module(name)
changed = sorted(k for k in set(before) | set(os.environ) if before.get(k) != os.environ.get(k))
print(json.dumps({"modules": modules, "writes": writes, "changed": changed}))
"""


def test_importing_every_module_writes_nothing_to_os_environ():
    unset = ("MUJOCO_", "PYOPENGL_", "WANDB_")  # so that a setdefault of ours would show
    env = {k: v for k, v in os.environ.items() if not k.startswith(unset)}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    run = subprocess.run(
        [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout.splitlines()[-1])
    assert {
        "marl_manip.envs",
        "marl_manip.nash",
        "marl_manip.trainers.train",
        "marl_manip.cli",
    } <= set(report["modules"]), report["modules"]
    package = str(ROOT / "marl_manip")
    ours = [(key, path) for key, path in report["writes"] if path.startswith(package)]
    assert not ours, f"importing marl_manip set {ours}"
    # Whatever changed was written by a dependency's own import (e.g. tensordict, ray), not by us.
    theirs = {key for key, _ in report["writes"]}
    assert set(report["changed"]) <= theirs, report
