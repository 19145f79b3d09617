"""Reading and checking a config and the command's help need none of the training stack: torch,
TorchRL, MuJoCo and dm_control (seconds of imports) load only for the verbs that run something.
Every public name of the packages that import theirs on first use resolves."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

HEAVY = ("torch", "torchrl", "tensordict", "mujoco", "dm_control")

PROBES = {
    "load_config": (
        "from marl_manip.trainers.config import load_config; "
        "load_config(['algo=gt_rl', 'env=sawyer2_dynamic', 'collector=ray'])"
    ),
    "load_train_config": (
        "from marl_manip.trainers.resume import load_train_config; load_train_config([])"
    ),
    "packages": (
        "import marl_manip.collectors, marl_manip.envs; "
        "marl_manip.envs.CarryConfig(robot='planar3')"
    ),
    "train --help": "from marl_manip.cli import main; main(['train', 'algo=vdn', '--help'])",
    "sweep --help": "from marl_manip.cli import main; main(['sweep', '--help'])",
}


@pytest.mark.parametrize("name", PROBES)
def test_config_and_help_import_no_training_stack(name):
    probe = (
        f"import contextlib, sys\nwith contextlib.suppress(SystemExit):\n    {PROBES[name]}\n"
        f"print('imported:', *(m for m in {HEAVY!r} if m in sys.modules))"
    )
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.splitlines()[-1] == "imported:", f"{name}: {run.stdout.splitlines()[-1]}"


@pytest.mark.parametrize("package", ["marl_manip.envs", "marl_manip.collectors"])
def test_every_lazy_name_resolves(package):
    module = importlib.import_module(package)
    for name in module.__all__:
        getattr(module, name)
        assert name in dir(module)
    with pytest.raises(AttributeError, match="has no attribute 'not_a_name'"):
        module.not_a_name  # noqa: B018
