"""The Ray collector's defaults (:func:`~marl_manip.collectors.make_collector`'s ``ray_*``
arguments), importable without torch, TorchRL or Ray: the training config reads them.
"""

from __future__ import annotations

__all__ = ["DEFAULT_RAY_INIT_KWARGS", "DEFAULT_RAY_REMOTE_CONFIG", "DEFAULT_RAY_START_TIMEOUT_S"]

#: ``ray.init`` keyword arguments used when ``ray_init_kwargs`` is ``None``: a local 2-CPU cluster
#: with no dashboard, no worker logs forwarded, and (through ``RAY_USAGE_STATS_ENABLED=0``, set
#: before Ray starts unless already set) no usage report sent anywhere.
DEFAULT_RAY_INIT_KWARGS = {"num_cpus": 2, "include_dashboard": False, "log_to_driver": False}
#: ``ray.remote`` options of each collector actor when ``ray_remote_config`` is ``None``.
DEFAULT_RAY_REMOTE_CONFIG = {"num_cpus": 1}
#: How long a Ray collector's actors have, by default, to start (be placed on a live node and
#: constructed) before :func:`~marl_manip.collectors.make_collector` gives up on them
#: (``ray_start_timeout_s``).
DEFAULT_RAY_START_TIMEOUT_S = 300.0
