"""Per-agent MLP as batched products, telling a shared network which agent it computes for."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "AgentMLP",
    "check_observation",
    "convert_legacy_state_dict",
    "refuse_legacy_state_dict",
]

# A parameter of the AgentMLP built on TorchRL's MultiAgentMLP: ``<prefix>mlp.params.<j>.<name>``,
# ``j`` the index in TorchRL's MLP ``Sequential`` (Linear layers at even ``j``, activations at odd).
_LEGACY_KEY = re.compile(r"^(?P<prefix>.*?)mlp\.params\.(?P<index>\d+)\.(?P<name>weight|bias)$")


class AgentMLP(nn.Module):
    r"""Per-agent MLP whose layers are batched products over the agents, with the agent's identity
    in its input.

    Computes what TorchRL's :class:`~torchrl.modules.MultiAgentMLP` computes (``depth`` hidden
    layers of ``num_cells``, ``activation_class`` between the layers, none after the last), but
    each layer is one product over all agents: with one network per agent, one
    :func:`torch.baddbmm` over the agents' stacked weights ``[n_agents, out, in]``; with shared
    parameters, one ordinary linear layer over the agent-flattened batch. No ``vmap`` and no
    parameter swapping per call. Parameters are initialised as ``MultiAgentMLP`` initialises
    them (each agent's layers as ``nn.Linear`` does, agent by agent), so the same seed gives the
    same weights.

    Maps ``obs [*B, n_agents, obs_dim]`` to ``[*B, n_agents, n_agent_outputs]``. With shared
    parameters (the default) every agent runs the same network, so on an env whose observation
    does not say which agent it belongs to (VMAS, PettingZoo MPE: egocentric observations) agent
    ``k`` cannot know that it is ``k``: a joint-action Q cannot tell which axis of its table is its
    own, and mirrored situations get one averaged value. With ``agent_index=True`` (the default
    when parameters are shared) the module appends a one-hot agent index ``[n_agents]`` to each
    agent's input itself. An observation that already carries one (ours,
    :class:`~marl_manip.envs.CooperativeCarryEnv`) then holds it twice, which costs ``n_agents``
    input weights per hidden unit and nothing else.

    ``centralized=True``: agent ``k`` reads all agents' observations ``[n_agents * obs_dim]``
    (plus its index). Unlike TorchRL's shared centralized MLP, whose agents all get the same
    output, a shared network here still gives each agent its own output.

    Parameters: ``layers.<i>.weight`` and ``layers.<i>.bias`` for layer ``i``, ``[n_agents, out,
    in]`` and ``[n_agents, out]`` with one network per agent, ``[out, in]`` and ``[out]`` when
    shared (``nn.Linear``'s layout, per agent).
    A ``state_dict`` of the ``MultiAgentMLP``-based layout (``mlp.params.<j>.weight``) is refused
    by :meth:`load_state_dict` with a message; :func:`convert_legacy_state_dict` maps it.

    Args:
        n_agent_inputs: per-agent observation size ``obs_dim``.
        n_agent_outputs: per-agent output size.
        n_agents: number of agents ``N``.

    Keyword Args:
        share_params: one network for all agents (``True``, default) or one per agent.
        centralized: each agent reads every agent's observation. Defaults to ``False``.
        agent_index: append the one-hot agent index; defaults to ``share_params`` (separate
            networks already know whose they are).
        depth, num_cells, activation_class, device: as in
            :class:`~torchrl.modules.MultiAgentMLP` (defaults 2, 256, ``nn.ReLU``, ``None``).
        layer_norm: normalize each hidden layer's features to zero mean and unit variance
            (:func:`torch.nn.functional.layer_norm` without affine parameters: no new
            parameters) before its ReLU (Ba et al., 2016). Defaults to ``False``.

    Examples:
        >>> import torch
        >>> from marl_manip.modules import AgentMLP
        >>> net = AgentMLP(4, 5, n_agents=2, num_cells=16)
        >>> obs = torch.zeros(3, 2, 4)  # [*B, n_agents, obs_dim]: both agents see the same
        >>> q = net(obs)
        >>> q.shape  # [*B, n_agents, n_agent_outputs]
        torch.Size([3, 2, 5])
        >>> bool((q[:, 0] != q[:, 1]).any())  # the shared network still tells them apart
        True
        >>> AgentMLP(4, 5, n_agents=2, num_cells=16, share_params=False).layers[0].weight.shape
        torch.Size([2, 16, 4])
    """

    def __init__(
        self,
        n_agent_inputs: int,
        n_agent_outputs: int,
        n_agents: int,
        *,
        share_params: bool = True,
        centralized: bool = False,
        agent_index: bool | None = None,
        depth: int = 2,
        num_cells: int | list[int] = 256,
        activation_class: type[nn.Module] = nn.ReLU,
        layer_norm: bool = False,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        if layer_norm and activation_class is not nn.ReLU:
            raise ValueError(
                f"layer_norm=True normalizes each hidden layer before a ReLU; got "
                f"activation_class={activation_class!r}, expected torch.nn.ReLU"
            )
        self.layer_norm = layer_norm
        self.n_agents, self.obs_dim = n_agents, n_agent_inputs
        self.share_params, self.centralized = share_params, centralized
        self.agent_index = share_params if agent_index is None else agent_index
        cells = [num_cells] * depth if isinstance(num_cells, int) else list(num_cells)
        inputs = n_agent_inputs * (n_agents if centralized else 1)
        sizes = [inputs + (n_agents if self.agent_index else 0), *cells, n_agent_outputs]
        stack = () if share_params else (n_agents,)
        self.layers = nn.ModuleList(
            LayerParameters(stack, inp, out, device=device)
            for inp, out in zip(sizes[:-1], sizes[1:], strict=True)
        )
        self.activations = nn.ModuleList(activation_class() for _ in cells)
        self.register_buffer("one_hot", torch.eye(n_agents, device=device), persistent=False)
        self.reset_parameters()

    @torch.no_grad()
    def reset_parameters(self) -> None:
        """``nn.Linear``'s initialisation for each agent's layers, in ``MultiAgentMLP``'s order
        (agent by agent, each agent's layers first to last, weight then bias)."""
        for k in range(1 if self.share_params else self.n_agents):
            for layer in self.layers:
                w, b = (layer.weight, layer.bias)
                w, b = (w, b) if self.share_params else (w[k], b[k])
                nn.init.kaiming_uniform_(w, a=math.sqrt(5))
                bound = 1.0 / math.sqrt(w.shape[1]) if w.shape[1] > 0 else 0.0
                nn.init.uniform_(b, -bound, bound)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """``observation [*B, n_agents, obs_dim]`` -> ``[*B, n_agents, n_agent_outputs]``."""
        return self._layers(self._inputs(observation), len(self.layers))

    def _inputs(self, observation: torch.Tensor) -> torch.Tensor:
        """Each agent's network input ``[*B, n_agents, inputs]`` (see the class docstring)."""
        check_observation(observation, self.n_agents, self.obs_dim)
        batch, x = observation.shape[:-2], observation
        if self.centralized:  # [*B, N, N * obs_dim]: every agent reads all observations
            x = x.flatten(-2).unsqueeze(-2).expand(*batch, self.n_agents, -1)
        if self.agent_index:  # [*B, N, inputs + N]: agent k's row ends with e_k
            x = torch.cat([x, self.one_hot.expand(*batch, -1, -1).to(x.dtype)], dim=-1)
        return x

    def _layers(self, x: torch.Tensor, count: int) -> torch.Tensor:
        """The first ``count`` layers on ``x [*B, N, in]`` -> ``[*B, N, out]`` (an activation
        after every layer but the network's last).

        The products run feature-major, ``W @ h`` on ``h [in, rows]``: with a narrow output (a
        15-action head) this is about twice as fast as ``h @ W.T`` with torch's CPU kernels, and
        no slower for the wide layers. A ``ReLU`` runs in place on the product it follows (the
        same values, without a module call and a new tensor per layer). With ``layer_norm``:
        :meth:`_normalized_layers`.
        """
        lead, n = x.shape[:-2], self.n_agents
        params = [(layer.weight, layer.bias.unsqueeze(-1)) for layer in self.layers][:count]
        if self.layer_norm:
            return self._normalized_layers(x, params)
        activations = [  # one per hidden layer: none after the head
            torch.relu_ if type(activation) is nn.ReLU else activation
            for activation in self.activations
        ]
        if self.share_params:  # one product over the agent-flattened batch: h [in, prod(B) * N]
            h = x.reshape(-1, x.shape[-1]).T
            for i, (weight, bias) in enumerate(params):
                h = torch.addmm(bias, weight, h)
                h = activations[i](h) if i < len(activations) else h
            return h.T.reshape(*lead, n, h.shape[0])
        # agent-major h [N, in, prod(B)]: agent k's columns times agent k's weights
        h = x.reshape(-1, n, x.shape[-1]).permute(1, 2, 0)
        for i, (weight, bias) in enumerate(params):
            h = torch.baddbmm(bias, weight, h)
            h = activations[i](h) if i < len(activations) else h
        return h.permute(2, 0, 1).reshape(*lead, n, h.shape[1])

    def _normalized_layers(self, x: torch.Tensor, params: list) -> torch.Tensor:
        """:meth:`_layers` with ``layer_norm``: row-major products ``h @ W.T``, each hidden one
        through :func:`torch.nn.functional.layer_norm` over its features (last, where torch's
        fused kernel wants them) and a ReLU in place."""
        lead, n, hidden = x.shape[:-2], self.n_agents, len(self.activations)
        if self.share_params:  # h [prod(B) * N, in]
            h = x.reshape(-1, x.shape[-1])
            for i, (weight, bias) in enumerate(params):
                h = torch.addmm(bias.squeeze(-1), h, weight.T)
                h = F.layer_norm(h, h.shape[-1:]).relu_() if i < hidden else h
            return h.reshape(*lead, n, h.shape[-1])
        h = x.reshape(-1, n, x.shape[-1]).transpose(0, 1)  # agent-major h [N, prod(B), in]
        for i, (weight, bias) in enumerate(params):
            h = torch.baddbmm(bias.transpose(-1, -2), h, weight.transpose(-1, -2))
            h = F.layer_norm(h, h.shape[-1:]).relu_() if i < hidden else h
        return h.transpose(0, 1).reshape(*lead, n, h.shape[-1])

    def hidden_and_head(
        self, observation: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The last hidden layer and the output layer, for callers that need only some outputs.

        Returns ``(hidden [*B, n_agents, num_cells[-1]], weight, bias)``: with shared parameters
        ``weight [n_agent_outputs, num_cells[-1]]`` and ``bias [n_agent_outputs]`` (one output
        layer, ``forward(obs) == hidden @ weight.T + bias``); with one network per agent
        ``weight [n_agents, n_agent_outputs, num_cells[-1]]`` and ``bias [n_agents,
        n_agent_outputs]`` (agent ``k``'s output is ``hidden[..., k, :] @ weight[k].T +
        bias[k]``). Differentiable in the parameters (the module's own, also when a loss has put
        its functional parameters in place).
        """
        hidden = self._layers(self._inputs(observation), len(self.layers) - 1)
        return hidden, self.layers[-1].weight, self.layers[-1].bias

    def _load_from_state_dict(
        self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, errors
    ) -> None:
        refuse_legacy_state_dict(state_dict, prefix)
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, errors
        )


class LayerParameters(nn.Module):
    """One layer's parameters for :class:`AgentMLP`: ``weight [*S, out, in]`` and ``bias [*S,
    out]``, ``S`` ``(n_agents,)`` for one network per agent or ``()`` for a shared one (the
    products are :class:`AgentMLP`'s)."""

    def __init__(self, stack: tuple[int, ...], inputs: int, outputs: int, *, device=None) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(*stack, outputs, inputs, device=device))
        self.bias = nn.Parameter(torch.empty(*stack, outputs, device=device))


def refuse_legacy_state_dict(state_dict: Mapping[str, object], prefix: str = "") -> None:
    """Raises a RuntimeError naming :func:`convert_legacy_state_dict` if ``state_dict`` holds
    AgentMLP parameters (under ``prefix``) in the ``MultiAgentMLP``-based layout."""
    legacy = sorted(
        k
        for k in state_dict
        if isinstance(k, str) and k.startswith(prefix) and _LEGACY_KEY.match(k[len(prefix) :])
    )
    if legacy:
        raise RuntimeError(
            f"the state_dict holds {len(legacy)} AgentMLP parameter(s) in the MultiAgentMLP "
            f"layout (e.g. {legacy[0]!r}), which AgentMLP now stores as layers.<i>.weight / "
            ".bias; convert it with marl_manip.modules.agent_mlp.convert_legacy_state_dict("
            "state_dict) and load the result."
        )


def convert_legacy_state_dict(state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Maps the parameters of a ``MultiAgentMLP``-based AgentMLP to this AgentMLP's names.

    ``state_dict`` may be any module's (a network's, a loss's with online and target
    parameters, a policy's): every key ``<prefix>mlp.params.<j>.weight`` / ``.bias``, ``j`` the
    index in TorchRL's MLP ``Sequential``, becomes ``<prefix>layers.<j // 2>.weight`` / ``.bias``
    for a Linear layer (even ``j``) and
    ``<prefix>activations.<j // 2>.<name>`` for an activation's parameter (odd ``j``). The tensors
    are the same (a per-agent layer is ``[n_agents, out, in]`` in both layouts). Every other key
    is kept as is (keys that are not strings too), so a converted or current ``state_dict`` comes
    back unchanged.

    Examples:
        >>> import torch
        >>> old = {"q.mlp.params.0.weight": torch.ones(8, 4), "q.mlp.params.2.bias": torch.ones(3)}
        >>> sorted(convert_legacy_state_dict(old))
        ['q.layers.0.weight', 'q.layers.1.bias']
    """
    converted = {}
    for key, value in state_dict.items():
        match = _LEGACY_KEY.match(key) if isinstance(key, str) else None
        if match is None:
            converted[key] = value
            continue
        layer, activation = divmod(int(match["index"]), 2)
        owner = "activations" if activation else "layers"  # odd j: an activation's (PReLU's)
        converted[f"{match['prefix']}{owner}.{layer}.{match['name']}"] = value
    return converted


def check_observation(observation: torch.Tensor, n_agents: int, obs_dim: int | None = None) -> None:
    """Raises a ValueError unless ``observation`` is ``[*B, n_agents, obs_dim]``.

    ``obs_dim=None`` accepts any observation size (the network that reads it checks it).
    """
    shape = tuple(observation.shape)
    if (
        observation.ndim < 2
        or shape[-2] != n_agents
        or (obs_dim is not None and shape[-1] != obs_dim)
    ):
        size = "obs_dim" if obs_dim is None else f"obs_dim={obs_dim}"
        raise ValueError(
            f"observation has shape {shape}; expected [*B, n_agents={n_agents}, {size}]."
        )
