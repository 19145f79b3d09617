"""marl-manip: cooperative multi-robot object manipulation with distributed multi-agent Q-learning.

Subpackages: ``envs`` (the dm_control task and its TorchRL env), ``nash`` (batched equilibrium
solvers), ``losses`` (``IndependentQLoss``, ``NashQLoss``), ``modules`` (Q networks, equilibrium
policies), ``collectors``, ``trainers``.

Importing any of them leaves ``os.environ`` as it was: the OpenGL backend that offscreen rendering
uses is the host's ``MUJOCO_GL`` (the ``marl-manip`` command picks ``egl`` when it is unset), and
wandb's mode and settings go to ``wandb.init`` (``logger.wandb_mode``; a ``WANDB_MODE`` the user set
wins).
"""

__version__ = "0.1.0"
