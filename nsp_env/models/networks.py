"""The NSP-SFM networks (paper Fig. 2, spec 2.1-2.2): Goal-Network and Collision-Network.

Both share one shape of recurrent agent encoder: (p~, v) -> Linear(4, 64) -> ReLU ->
LSTMCell(64, 256) -> Linear(256, 16). The Goal-Network decodes [agent code, destination code] to
tau; the Collision-Network decodes [agent code, neighbour code] to k_nj for each real pair.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from nsp_env.models.config import NSPConfig


def mlp(sizes: Sequence[int]) -> nn.Sequential:
    """Linear layers with ReLU between them and no final activation (the NSP release's MLP)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


LSTMState = tuple[Tensor, Tensor]


class AgentEncoder(nn.Module):
    """Recurrent encoder of an agent's own state (p~, v): one LSTM step per frame."""

    def __init__(self, config: NSPConfig, dropout: float = 0.0):
        super().__init__()
        self.embed = nn.Sequential(nn.Linear(4, config.embed_dim), nn.ReLU(), nn.Dropout(dropout))
        self.cell = nn.LSTMCell(config.embed_dim, config.hidden_dim)
        self.out = nn.Linear(config.hidden_dim, config.code_dim)
        self.hidden_dim = config.hidden_dim

    def initial_state(self, n: int, like: Tensor) -> LSTMState:
        """Zero hidden and cell states for n agents (every rollout starts from zero)."""
        zeros = like.new_zeros(n, self.hidden_dim)
        return zeros, zeros.clone()

    def forward(self, position: Tensor, velocity: Tensor, state: LSTMState) -> LSTMState:
        """Feed one frame ``[A, 2]`` + ``[A, 2]`` and return the new (h, c)."""
        return self.cell(self.embed(torch.cat([position, velocity], -1)), state)

    def code(self, state: LSTMState) -> Tensor:
        """``[A, code_dim]`` the agent code from the hidden state."""
        return self.out(state[0])


class GoalNetwork(nn.Module):
    """tau = tau_a sigmoid(NN(agent code, destination code)) + tau_b (paper eq. 4)."""

    def __init__(self, config: NSPConfig, dropout: float = 0.0):
        super().__init__()
        self.config = config
        self.encoder = AgentEncoder(config, dropout)
        c = config.code_dim
        self.destination = mlp([2, 64, 256, c])
        self.decoder = mlp([2 * c, *config.decoder_dims, 1])

    def tau(self, state: LSTMState, destination: Tensor) -> Tensor:
        """``[A]`` relaxation time, s; ``destination`` is p~_T (translated goal), px."""
        code = torch.cat([self.encoder.code(state), self.destination(destination)], -1)
        raw = self.decoder(code).squeeze(-1)
        return self.config.tau_a * torch.sigmoid(raw) + self.config.tau_b


class CollisionNetwork(nn.Module):
    """k_nj = k_a sigmoid(NN(agent code of n, neighbour code of j)) + k_b (paper eq. 5)."""

    def __init__(self, config: NSPConfig):
        super().__init__()
        self.config = config
        self.encoder = AgentEncoder(config)
        c = config.code_dim
        self.neighbour = mlp([4, 64, 256, c])
        self.decoder = mlp([2 * c, *config.decoder_dims, 1])
        nn.init.constant_(self.decoder[-1].bias, config.collision_logit_init)

    def k(self, state: LSTMState, pair_agent: Tensor, neighbour_state: Tensor) -> Tensor:
        """``[P]`` k_nj for real pairs only.

        Args:
            state: LSTM state of all agents.
            pair_agent: ``[P]`` row of the repelled agent n in ``state``.
            neighbour_state: ``[P, 4]`` the neighbour's (x, y, vx, vy), positions relative to
                agent n's first observed position (spec 2.2), px and px/s.
        """
        agent_code = self.encoder.code(state)[pair_agent]
        code = torch.cat([agent_code, self.neighbour(neighbour_state)], -1)
        raw = self.decoder(code).squeeze(-1)
        return self.config.k_a * torch.sigmoid(raw) + self.config.k_b


class NSPModel(nn.Module):
    """The deterministic part of NSP-SFM: theta = {tau, k_nj, k_env} from the networks.

    Attributes:
        goal: the Goal-Network (tau).
        collision: the Collision-Network (k_nj).
        k_env: learnable environment repulsion strength, px^2/s^2 (init 65).
    """

    def __init__(self, config: NSPConfig, goal_dropout: float = 0.0):
        super().__init__()
        self.config = config
        self.goal = GoalNetwork(config, goal_dropout)
        self.collision = CollisionNetwork(config)
        self.k_env = nn.Parameter(torch.tensor(float(config.k_env_init)))
