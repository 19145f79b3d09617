"""The machinery shared by the group Q losses (:class:`IndependentQLoss`, :class:`NashQLoss`).

Both wrap the Q network with a value stage (the greedy or the Nash state value) so that TorchRL's
value estimators (TD(0), TD(1), TD(lambda)) can bootstrap through it, keep target parameters via
``convert_to_functional``, and declare the same data keys. Subclasses hold the ``_AcceptedKeys`` and
the loss itself.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import ValueEstimators, dispatch_value_estimator
from torchrl.objectives.value import ValueEstimatorBase

from marl_manip.losses._utils import refresh_sequence_keys

__all__ = ["GroupQLoss"]


class GroupQLoss(LossModule):
    """Base of the per-agent Q losses: ``value_network`` is
    ``TensorDictSequential(q_net, value_stage)``."""

    default_value_estimator = ValueEstimators.TD0
    out_keys = ["loss"]
    SUPPORTED_VALUE_ESTIMATORS = (
        ValueEstimators.TD0,
        ValueEstimators.TD1,
        ValueEstimators.TDLambda,
    )

    value_network: TensorDictModule
    value_network_params: TensorDictParams
    target_value_network_params: TensorDictParams

    # ----------------------------------------------------------------- keys
    def _forward_value_estimator_keys(self, **kwargs) -> None:
        refresh_sequence_keys(self.value_network)  # the value stage reads tensor_keys
        if self._value_estimator is not None:
            self._value_estimator.set_keys(**self._estimator_keys())
        self._set_in_keys()

    def _estimator_keys(self) -> dict:
        keys = self.tensor_keys
        return {
            "advantage": keys.advantage,
            "value_target": keys.value_target,
            "value": keys.value,
            "reward": keys.reward,
            "done": keys.done,
            "terminated": keys.terminated,
            "steps_to_next_obs": keys.steps_to_next_obs,
        }

    def _set_in_keys(self):
        net_in_keys = self.value_network.module[0].in_keys
        keys = [
            self.tensor_keys.action,
            ("next", self.tensor_keys.reward),
            ("next", self.tensor_keys.done),
            ("next", self.tensor_keys.terminated),
            *net_in_keys,
            *[("next", key) for key in net_in_keys],
        ]
        self._in_keys = list(dict.fromkeys(keys))

    @property
    def in_keys(self):
        if self._in_keys is None:
            self._set_in_keys()
        return self._in_keys

    def make_value_estimator(self, value_type: ValueEstimators = None, **hyperparams):
        if value_type is None:
            value_type = self.default_value_estimator
        if isinstance(value_type, ValueEstimatorBase) or (
            isinstance(value_type, type) and issubclass(value_type, ValueEstimatorBase)
        ):
            return LossModule.make_value_estimator(self, value_type, **hyperparams)
        dispatch_value_estimator(
            self,
            value_type,
            supported=self.SUPPORTED_VALUE_ESTIMATORS,
            tensor_keys=self._estimator_keys(),
            value_network=self.value_network,
            **hyperparams,
        )
        return self

    def _network_output(
        self, tensordict: TensorDictBase, params: TensorDictBase, key: NestedKey
    ) -> torch.Tensor:
        """Run the Q network (not the value stage) with ``params``; return its output at ``key``."""
        with params.to_module(self.value_network, preserve_module_state=False):
            self.value_network.module[0](tensordict)
        return tensordict.get(key)
