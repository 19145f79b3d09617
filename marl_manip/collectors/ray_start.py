"""``StartBoundedRayCollector``: TorchRL's ``RayCollector`` whose actors must start within a bound.

A Ray actor that no live node has room for stays pending until room appears, which may be never:
a cluster whose only worker node was lost (the head keeps no CPUs for collectors), an actor asking
for a custom resource that only a lost node had, or a node that was still draining when the actor
was placed on it and is gone since (Ray then reschedules the actor, and it waits).
``RayCollector``'s constructor waits on its actors with ``ray.get`` and no timeout, so such a
collector would never be built and the run would hang. Here the constructor gives its actors
``start_timeout_s`` to start (placed on a node and constructed); if any has not, it kills them all,
releases its hold on the Ray runtime and raises
:class:`~marl_manip.collectors.factory.RayActorStartError`.

Imported by :func:`~marl_manip.collectors.make_collector` only for ``kind="ray"`` (importing it
imports Ray).
"""

from __future__ import annotations

import ray
from torchrl.collectors.distributed import RayCollector

from marl_manip.collectors.factory import RayActorStartError

__all__ = ["StartBoundedRayCollector"]


class StartBoundedRayCollector(RayCollector):
    """A :class:`~torchrl.collectors.distributed.RayCollector` whose actors have ``start_timeout_s``
    seconds to start.

    Args:
        *args, **kwargs: :class:`~torchrl.collectors.distributed.RayCollector`'s.

    Keyword Args:
        start_timeout_s: how long every actor has, from its creation, to be placed on a live node
            and constructed (``> 0``; :func:`~marl_manip.collectors.make_collector` checks it).

    Raises:
        RayActorStartError: some actor had not started after ``start_timeout_s``; every actor of
            this collector was killed and its hold on the Ray runtime released.
    """

    def __init__(self, *args, start_timeout_s: float, **kwargs) -> None:
        self.start_timeout_s = start_timeout_s
        super().__init__(*args, **kwargs)

    def add_collectors(self, create_env_fn, num_envs, policy, collector_kwargs, remote_configs):
        """Create the actors (as ``RayCollector`` does), then wait for them to start."""
        super().add_collectors(create_env_fn, num_envs, policy, collector_kwargs, remote_configs)
        probes = [actor.__ray_ready__.remote() for actor in self.remote_collectors]
        _, pending = ray.wait(probes, num_returns=len(probes), timeout=self.start_timeout_s)
        if not pending:
            return  # an actor whose constructor raised is ready too: RayCollector raises its error
        asked = remote_configs[0]
        names = {"CPU", "GPU", *asked.get("resources", {})}
        free = {k: v for k, v in ray.available_resources().items() if k in names}
        self.shutdown()  # kills the actors, pending ones included; the last holder stops Ray
        raise RayActorStartError(
            f"{len(pending)} of {len(probes)} Ray collector actors ({asked}) had not started "
            f"after ray_start_timeout_s={self.start_timeout_s:g} s: no live node of the Ray "
            f"cluster had room for them (available now: {free})"
        )
