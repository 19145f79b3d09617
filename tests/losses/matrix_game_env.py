"""A tabular two-player stochastic game as a real TorchRL env (a test fixture for the losses).

:class:`TabularGameEnv` plays a general-sum stochastic game with a finite state set: in state
``s`` the agents pick ``(a1, a2)``, agent ``k`` receives ``payoffs[s, k, a1, a2]`` and the game
moves to ``s' ~ transitions[s, a1, a2]``. Landing in a terminal state ends the episode
(``terminated``). A repeated matrix game with horizon ``H`` is the chain ``0 -> 1 -> ... -> H``
(:func:`repeated_matrix_game`).

Layout (the marl_manip "agents" group, done at the root only, as VMAS does):

- ``("agents", "observation")``: ``[*B, 2, S + 2]`` one-hot state followed by one-hot agent index.
- ``"state"``: ``[*B, S]`` one-hot state.
- ``("agents", "action")``: ``int64 [*B, 2]``, ``Categorical(A)``.
- ``("next", "agents", "reward")``: ``[*B, 2, 1]``.
- ``("next", "done" | "terminated" | "truncated")``: ``bool [*B, 1]``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

N_AGENTS = 2

# Payoff bimatrices [2, A1, A2] (row player first) of the games in the tests.
COORDINATION = torch.tensor([[10.0, 0.0], [0.0, 5.0]]).expand(2, 2, 2).clone()
CLIMBING = torch.tensor([[11.0, -30.0, 0.0], [-30.0, 7.0, 6.0], [0.0, 0.0, 5.0]]).expand(2, 3, 3)
CLIMBING = CLIMBING.clone()
# Prisoner's dilemma, action 0 = cooperate, 1 = defect.
PRISONERS_DILEMMA = torch.stack(
    [torch.tensor([[3.0, 0.0], [5.0, 1.0]]), torch.tensor([[3.0, 5.0], [0.0, 1.0]])]
)


class TabularGameEnv(EnvBase):
    """Two-player general-sum stochastic game on a finite state set.

    Args:
        payoffs: ``[S, 2, A, A]``, ``payoffs[s, k, a1, a2]`` is agent ``k``'s reward.
        transitions: ``[S, A, A, S]`` transition probabilities (rows sum to 1).
        terminal: ``bool [S]``, states that end the episode.
        arrival_rewards: optional ``[S, 2]``, added to agent ``k``'s reward on landing in ``s'``.
        initial_state: the state every episode starts in; ``None`` draws it uniformly among
            the non-terminal states (i.i.d. coverage for off-policy tests).
        num_envs: batch size of the env.
        seed: seed of the env's generator (transitions and initial states).
    """

    def __init__(
        self,
        payoffs: torch.Tensor,
        transitions: torch.Tensor,
        terminal: torch.Tensor,
        *,
        arrival_rewards: torch.Tensor | None = None,
        initial_state: int | None = 0,
        num_envs: int = 1,
        seed: int = 0,
    ) -> None:
        n_states, n_agents, n_actions, n_actions2 = payoffs.shape
        if n_agents != N_AGENTS or n_actions != n_actions2:
            raise ValueError(f"payoffs must be [S, 2, A, A], got {tuple(payoffs.shape)}.")
        if transitions.shape != (n_states, n_actions, n_actions, n_states):
            raise ValueError(
                f"transitions must be [S, A, A, S] = {(n_states, n_actions, n_actions, n_states)}, "
                f"got {tuple(transitions.shape)}."
            )
        if not torch.allclose(transitions.sum(-1), torch.ones(())):
            raise ValueError("transitions must sum to 1 over the next state.")
        super().__init__(batch_size=torch.Size([num_envs]))
        self.payoffs = payoffs.float()
        self.transitions = transitions.float()
        self.terminal = terminal.bool()
        if arrival_rewards is None:
            arrival_rewards = torch.zeros(n_states, N_AGENTS)
        self.arrival_rewards = arrival_rewards.float()
        self.initial_state = initial_state
        self.n_states, self.n_actions = n_states, n_actions
        self.obs_dim = n_states + N_AGENTS
        self._make_specs()
        self.set_seed(seed)
        self._state = self._initial_states()

    def _make_specs(self) -> None:
        B, S, A, n = self.batch_size, self.n_states, self.n_actions, N_AGENTS
        # agents group [n] -> batched [*B, n]
        self.observation_spec = Composite(
            agents=Composite(observation=Bounded(0.0, 1.0, shape=(n, self.obs_dim)), shape=(n,)),
            state=Bounded(0.0, 1.0, shape=(S,)),
        ).expand(*B)
        self.action_spec = Composite(
            agents=Composite(action=Categorical(A, shape=(n,), dtype=torch.int64), shape=(n,))
        ).expand(*B)
        self.reward_spec = Composite(
            agents=Composite(reward=Unbounded(shape=(n, 1)), shape=(n,))
        ).expand(*B)
        self.done_spec = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool),
        ).expand(*B)

    def _observe(self, state: torch.Tensor) -> TensorDict:
        s_hot = torch.nn.functional.one_hot(state, self.n_states).float()  # [*B, S]
        agent_hot = torch.eye(N_AGENTS).expand(*state.shape, N_AGENTS, N_AGENTS)
        obs = torch.cat([s_hot.unsqueeze(-2).expand(*state.shape, N_AGENTS, -1), agent_hot], -1)
        return TensorDict(
            {"agents": TensorDict({"observation": obs}, [*state.shape, N_AGENTS]), "state": s_hot},
            state.shape,
        )

    def _initial_states(self) -> torch.Tensor:
        if self.initial_state is not None:
            return torch.full(self.batch_size, self.initial_state, dtype=torch.long)
        start = (~self.terminal).float().expand(*self.batch_size, -1)
        return torch.multinomial(start, 1, generator=self._rng).squeeze(-1)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get("_reset", default=None)
        if reset is None:
            self._state = self._initial_states()
        else:
            self._state = torch.where(
                reset.view(self.batch_size), self._initial_states(), self._state
            )
        out = self._observe(self._state)
        flag = torch.zeros(*self.batch_size, 1, dtype=torch.bool)
        out.update({"done": flag, "terminated": flag.clone(), "truncated": flag.clone()})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(("agents", "action"))  # [*B, 2]
        s, a1, a2 = self._state, action[..., 0], action[..., 1]
        probs = self.transitions[s, a1, a2]  # [*B, S]
        self._state = torch.multinomial(probs, 1, generator=self._rng).squeeze(-1)
        reward = self.payoffs[s, :, a1, a2] + self.arrival_rewards[self._state]  # [*B, 2]
        reward = reward.unsqueeze(-1)
        out = self._observe(self._state)
        terminated = self.terminal[self._state].unsqueeze(-1)
        out.set(("agents", "reward"), reward)
        out.update(
            {
                "done": terminated,
                "terminated": terminated.clone(),
                "truncated": torch.zeros_like(terminated),
            }
        )
        return out

    def _set_seed(self, seed: int | None) -> None:
        self._rng = torch.Generator().manual_seed(0 if seed is None else seed)


def repeated_matrix_game(bimatrix: torch.Tensor, horizon: int, **kwargs) -> TabularGameEnv:
    """The stage game ``bimatrix [2, A, A]`` played ``horizon`` times (states 0..H, H terminal)."""
    n_actions = bimatrix.shape[-1]
    n_states = horizon + 1
    payoffs = bimatrix.expand(n_states, *bimatrix.shape).clone()
    transitions = torch.zeros(n_states, n_actions, n_actions, n_states)
    for t in range(n_states):
        transitions[t, :, :, min(t + 1, horizon)] = 1.0
    terminal = torch.zeros(n_states, dtype=torch.bool)
    terminal[horizon] = True
    return TabularGameEnv(payoffs, transitions, terminal, **kwargs)


def expected_payoffs(env: TabularGameEnv) -> torch.Tensor:
    """``R[s, k, a1, a2]``: expected immediate reward, arrival rewards included."""
    arrival = torch.einsum("sabt,tk->skab", env.transitions, env.arrival_rewards)
    return env.payoffs + arrival


def nash_value_iteration(env: TabularGameEnv, gamma: float, n_iter: int = 300, **solver_kwargs):
    """Reference Nash Q of ``env`` by value iteration with exact stage-game solutions.

    ``Q^k(s, a) = R^k(s, a) + gamma * sum_s' P(s' | s, a) V^k(s')`` with ``V^k(s')`` the
    ``solve_bimatrix`` value of the stage game ``Q(s')`` (0 at terminal states).

    Returns:
        ``(Q [S, 2, A, A], V [S, 2])``.
    """
    from marl_manip.nash import solve_bimatrix

    reward = expected_payoffs(env).double()
    transitions = env.transitions.double()
    live = (~env.terminal).double()
    value = torch.zeros(env.n_states, N_AGENTS, dtype=torch.float64)
    for _ in range(n_iter):
        q = reward + gamma * torch.einsum("sabt,tk->skab", transitions, value * live[:, None])
        solution = solve_bimatrix(q[:, 0], q[:, 1], **solver_kwargs)
        value = solution.values
    return q, value * live[:, None]


# Actions of the grid games: up, down, left, right as (d_row, d_col).
_MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))
GOAL_REWARD = 100.0
COLLISION_PENALTY = -1.0


def grid_game(
    rows: int = 3, cols: int = 3, *, slip: float = 0.0, **kwargs
) -> tuple[TabularGameEnv, int]:
    """Hu & Wellman's grid game 1 on a ``rows x cols`` grid, with an optional slip probability.

    Agent 1 starts bottom-left and must reach the top-right cell, agent 2 starts bottom-right and
    must reach the top-left cell; 4 actions (up, down, left, right; off-grid moves stay). Entering
    one's goal pays ``GOAL_REWARD`` and ends the game; when both intended cells coincide the
    agents stay and each pays ``COLLISION_PENALTY``. With ``slip > 0`` each agent's move fails
    (it stays) independently with that probability, and a move into the cell the other agent
    ends up in is undone (no penalty). States are the ordered pairs of distinct cells; those with
    an agent on its goal are terminal.

    Returns:
        ``(env, start_state)``.
    """
    cells = rows * cols
    start = ((rows - 1) * cols, rows * cols - 1)
    goal = (cols - 1, 0)
    pairs = [(p, q) for p in range(cells) for q in range(cells) if p != q]
    index = {pair: i for i, pair in enumerate(pairs)}
    n_states, n_actions = len(pairs), len(_MOVES)

    def move(cell: int, action: int) -> int:
        r, c = divmod(cell, cols)
        dr, dc = _MOVES[action]
        r2, c2 = min(max(r + dr, 0), rows - 1), min(max(c + dc, 0), cols - 1)
        return r2 * cols + c2

    payoffs = torch.zeros(n_states, N_AGENTS, n_actions, n_actions)
    transitions = torch.zeros(n_states, n_actions, n_actions, n_states)
    terminal = torch.tensor([p == goal[0] or q == goal[1] for p, q in pairs])
    arrival = torch.tensor(
        [[GOAL_REWARD * (p == goal[0]), GOAL_REWARD * (q == goal[1])] for p, q in pairs]
    )
    for (p, q), s in index.items():
        for a1 in range(n_actions):
            for a2 in range(n_actions):
                n1, n2 = move(p, a1), move(q, a2)
                if terminal[s] or n1 == n2:
                    payoffs[s, :, a1, a2] = 0.0 if terminal[s] else COLLISION_PENALTY
                    transitions[s, a1, a2, s] = 1.0
                    continue
                for ok1, pr1 in ((True, 1.0 - slip), (False, slip)):
                    for ok2, pr2 in ((True, 1.0 - slip), (False, slip)):
                        m1, m2 = (n1 if ok1 else p), (n2 if ok2 else q)
                        if m1 == m2:  # one moved into the other's resting cell: undo it
                            m1, m2 = (p, m2) if m1 != p else (m1, q)
                        transitions[s, a1, a2, index[(m1, m2)]] += pr1 * pr2
    env = TabularGameEnv(payoffs, transitions, terminal, arrival_rewards=arrival, **kwargs)
    return env, index[start]


# The two-state game: state 0 is the prisoner's dilemma, state 1 a general-sum "pennies" game
# with a unique mixed equilibrium (row plays 0 w.p. 3/4, column w.p. 1/3; values 2/3 and 3/4).
PENNIES = torch.stack(
    [torch.tensor([[2.0, 0.0], [0.0, 1.0]]), torch.tensor([[0.0, 1.0], [3.0, 0.0]])]
)
PENNIES_VALUES = (2.0 / 3.0, 3.0 / 4.0)
P_CONTINUE_CC, P_CONTINUE, P_STAY = 0.9, 0.3, 0.5


def two_state_game(**kwargs) -> TabularGameEnv:
    """A general-sum stochastic game with hand-computable Nash values.

    State 0 plays :data:`PRISONERS_DILEMMA`; mutual cooperation moves to state 1 with probability
    ``P_CONTINUE_CC`` and any other joint action with ``P_CONTINUE``, else the game ends. State 1
    plays :data:`PENNIES` and stays there with probability ``P_STAY``, else ends. Defection stays
    dominant in state 0 for ``gamma <= 0.9``, so the stationary equilibrium is unique (see
    :func:`two_state_nash_values`).
    """
    payoffs = torch.stack([PRISONERS_DILEMMA, PENNIES, torch.zeros(2, 2, 2)])
    transitions = torch.zeros(3, 2, 2, 3)
    transitions[0, :, :, 1], transitions[0, :, :, 2] = P_CONTINUE, 1.0 - P_CONTINUE
    transitions[0, 0, 0, 1], transitions[0, 0, 0, 2] = P_CONTINUE_CC, 1.0 - P_CONTINUE_CC
    transitions[1, :, :, 1], transitions[1, :, :, 2] = P_STAY, 1.0 - P_STAY
    transitions[2, :, :, 2] = 1.0
    terminal = torch.tensor([False, False, True])
    return TabularGameEnv(payoffs, transitions, terminal, **kwargs)


def two_state_nash_values(gamma: float) -> torch.Tensor:
    """``V [2 states, 2 agents]`` of :func:`two_state_game`, by hand.

    ``V^k(1) = v^k / (1 - gamma P_STAY)`` with ``v`` the pennies values, and since (D, D) is
    played in state 0, ``V^k(0) = 1 + gamma P_CONTINUE V^k(1)``.
    """
    v1 = torch.tensor(PENNIES_VALUES, dtype=torch.float64) / (1.0 - gamma * P_STAY)
    v0 = 1.0 + gamma * P_CONTINUE * v1
    return torch.stack([v0, v1])


class TabularJointQ(torch.nn.Module):
    """A table ``Q [S, n_agents, A, A]`` read through the one-hot state ``[*B, S]``."""

    def __init__(self, n_states: int, n_actions: int, n_agents: int = N_AGENTS) -> None:
        super().__init__()
        self.table = torch.nn.Parameter(torch.zeros(n_states, n_agents, n_actions, n_actions))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return torch.einsum("...s,skab->...kab", state, self.table)


class TabularQ(torch.nn.Module):
    """A per-agent table ``Q [S, n_agents, A]`` read through the one-hot state ``[*B, S]``."""

    def __init__(self, n_states: int, n_actions: int, n_agents: int = N_AGENTS) -> None:
        super().__init__()
        self.table = torch.nn.Parameter(torch.zeros(n_states, n_agents, n_actions))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return torch.einsum("...s,ska->...ka", state, self.table)


def uniform_random_policy(env: TabularGameEnv, generator: torch.Generator):
    """A policy writing uniformly random joint actions (full exploration for off-policy Q)."""

    def policy(td: TensorDictBase) -> TensorDictBase:
        action = torch.randint(env.n_actions, (*env.batch_size, N_AGENTS), generator=generator)
        td.set(("agents", "action"), action)
        return td

    return policy
