"""Per-agent MLP that tells a shared network which agent it computes for."""

from __future__ import annotations

import torch
from torch import nn
from torchrl.modules import MultiAgentMLP


class AgentMLP(nn.Module):
    r"""TorchRL's :class:`~torchrl.modules.MultiAgentMLP` with the agent's identity in its input.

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
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        self.n_agents, self.obs_dim = n_agents, n_agent_inputs
        self.centralized = centralized
        self.agent_index = share_params if agent_index is None else agent_index
        inputs = n_agent_inputs * (n_agents if centralized else 1)
        self.mlp = MultiAgentMLP(
            n_agent_inputs=inputs + (n_agents if self.agent_index else 0),
            n_agent_outputs=n_agent_outputs,
            n_agents=n_agents,
            centralized=False,  # done here, so that a shared network still sees whose input it is
            share_params=share_params,
            depth=depth,
            num_cells=num_cells,
            activation_class=activation_class,
            device=device,
        )
        self.register_buffer("one_hot", torch.eye(n_agents, device=device), persistent=False)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """``observation [*B, n_agents, obs_dim]`` -> ``[*B, n_agents, n_agent_outputs]``."""
        return self.mlp(self._inputs(observation))

    def _inputs(self, observation: torch.Tensor) -> torch.Tensor:
        """Each agent's network input ``[*B, n_agents, inputs]`` (see the class docstring)."""
        check_observation(observation, self.n_agents, self.obs_dim)
        batch, x = observation.shape[:-2], observation
        if self.centralized:  # [*B, N, N * obs_dim]: every agent reads all observations
            x = x.flatten(-2).unsqueeze(-2).expand(*batch, self.n_agents, -1)
        if self.agent_index:  # [*B, N, inputs + N]: agent k's row ends with e_k
            x = torch.cat([x, self.one_hot.expand(*batch, -1, -1).to(x.dtype)], dim=-1)
        return x

    def hidden_and_head(
        self, observation: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The last hidden layer and the output layer, for callers that need only some outputs.

        Returns ``(hidden [*B, n_agents, num_cells[-1]], weight, bias)``: with shared parameters
        ``weight [n_agent_outputs, num_cells[-1]]`` and ``bias [n_agent_outputs]`` (one output
        layer, ``forward(obs) == hidden @ weight.T + bias``); with one network per agent
        ``weight [n_agents, n_agent_outputs, num_cells[-1]]`` and ``bias [n_agents,
        n_agent_outputs]`` (agent ``k``'s output is ``hidden[..., k, :] @ weight[k].T +
        bias[k]``). Differentiable in the parameters (the current ones, also under a loss's
        functional parameters).

        Raises:
            ValueError: the network's last layer is not ``nn.Linear``.
        """
        net = self.mlp._empty_net  # TorchRL's MLP: [..., Linear, activation, Linear]
        *body, (head_name, head) = net.named_children()
        if not isinstance(head, nn.Linear):
            raise ValueError(f"the network's last layer is {type(head).__name__}, not Linear")
        hidden = self._inputs(observation)
        if self.mlp.share_params:
            with self.mlp.params.to_module(net, preserve_module_state=False):
                for _, layer in body:
                    hidden = layer(hidden)
                return hidden, head.weight, head.bias
        # One network per agent: the stacked parameters [n_agents, ...] as batched products
        # (what MultiAgentMLP's vmap computes, without vmap).
        params = self.mlp.params
        for name, layer in body:
            if isinstance(layer, nn.Linear):
                hidden = per_agent_linear(hidden, params[name, "weight"], params[name, "bias"])
            else:
                hidden = layer(hidden)
        return hidden, params[head_name, "weight"], params[head_name, "bias"]


def per_agent_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """Agent ``k``'s linear layer on its row: ``x [*B, N, in]``, ``weight [N, out, in]``,
    ``bias [N, out]`` -> ``[*B, N, out]``."""
    return torch.einsum("...ni,noi->...no", x, weight) + bias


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
