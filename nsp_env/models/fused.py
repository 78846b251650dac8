"""Inference kernels for simulating with the NSP networks: both encoders in one op, blocked MLPs.

Simulation runs the Goal- and Collision-Network encoders on the same input (p~, v) every step.
`EncoderPair` stacks their weights so that one step of both is one embedding matmul, one batched
matmul for both LSTM gate sets (input and hidden weights concatenated, K = E + H) and one set
of pointwise gate ops, instead of two `nn.LSTMCell` calls of two matmuls each. Large batches are
processed in row blocks (`blocked_rows`) so that activations stay a few MB: one [16k, 512]
float32 activation is 32 MB, which glibc maps and unmaps on every allocation, and the page
faults then cost more than the arithmetic.

The weights are copied from the trained modules at construction (inference only; training uses
the modules themselves). Results match the modules to float32 rounding (tests check 1e-5).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

from nsp_env.models.networks import AgentEncoder, NSPModel

#: Rows per block: keeps the widest activation (rows x 1024 gates, x 2 encoders) under 16 MB.
BLOCK_ROWS = 2048

#: (h, c), each ``[2, A, H]``: index 0 is the Goal-Network encoder, 1 the Collision-Network's.
PairState = tuple[Tensor, Tensor]


def blocked_rows(fn: Callable[..., Tensor], *rows: Tensor, block: int = BLOCK_ROWS) -> Tensor:
    """``fn(*rows)`` on row blocks of the ``[R, ...]`` tensors, concatenated (one call if small)."""
    if rows[0].shape[0] <= block:
        return fn(*rows)
    parts = zip(*(r.split(block) for r in rows), strict=True)
    return torch.cat([fn(*part) for part in parts])


class InferenceMLP:
    """The forward of a Linear/ReLU `nn.Sequential` with in-place ReLUs (no autograd).

    Holds the layers' weights (not closures), so simulators that use it pickle and deep-copy.
    """

    def __init__(self, layers: nn.Sequential):
        self.steps = [(m.weight, m.bias) if isinstance(m, nn.Linear) else None for m in layers]

    def __call__(self, x: Tensor) -> Tensor:
        for weights in self.steps:
            x = x.relu_() if weights is None else torch.nn.functional.linear(x, *weights)
        return x


class EncoderPair:
    """The two agent encoders of an `NSPModel` stepped together (paper Fig. 2, spec 2.1-2.2)."""

    def __init__(self, model: NSPModel):
        encoders: tuple[AgentEncoder, AgentEncoder] = (model.goal.encoder, model.collision.encoder)
        with torch.no_grad():
            embed = [e.embed[0] for e in encoders]
            # x [A, 4] @ [4, 2E] -> both embeddings at once.
            self.embed_weight = torch.cat([m.weight for m in embed]).T.contiguous()
            self.embed_bias = torch.cat([m.bias for m in embed])
            # [e, h] [2, A, E + H] @ [2, E + H, 4H]: input and hidden gate weights stacked.
            self.gate_weight = torch.stack(
                [torch.cat([e.cell.weight_ih, e.cell.weight_hh], 1).T for e in encoders]
            ).contiguous()
            self.gate_bias = torch.stack(
                [(e.cell.bias_ih + e.cell.bias_hh) for e in encoders]
            ).unsqueeze(1)
            self.out_weight = torch.stack([e.out.weight.T for e in encoders]).contiguous()
            self.out_bias = torch.stack([e.out.bias for e in encoders]).unsqueeze(1)
        self.hidden_dim = encoders[0].hidden_dim
        self.embed_dim = embed[0].out_features
        self.dt = model.config.dt

    def initial_state(self, n: int, like: Tensor) -> PairState:
        """Zero (h, c) ``[2, n, H]`` for both encoders."""
        zeros = like.new_zeros(2, n, self.hidden_dim)
        return zeros, zeros.clone()

    def step(self, position: Tensor, velocity: Tensor, state: PairState) -> PairState:
        """Feed one frame ``[A, 2]`` + ``[A, 2]`` to both LSTMs; the new (h, c) ``[2, A, H]``."""
        h, c = state
        if position.shape[0] <= BLOCK_ROWS:
            return self._step(position, velocity, h, c)
        parts = [
            self._step(p, v, hh, cc)
            for p, v, hh, cc in zip(
                position.split(BLOCK_ROWS),
                velocity.split(BLOCK_ROWS),
                h.split(BLOCK_ROWS, 1),
                c.split(BLOCK_ROWS, 1),
                strict=True,
            )
        ]
        return torch.cat([p[0] for p in parts], 1), torch.cat([p[1] for p in parts], 1)

    def _step(self, position: Tensor, velocity: Tensor, h: Tensor, c: Tensor) -> PairState:
        x = torch.cat([position, velocity], -1)
        embedded = torch.addmm(self.embed_bias, x, self.embed_weight).relu_()
        embedded = embedded.view(-1, 2, self.embed_dim).transpose(0, 1)  # [2, A, E]
        gates = torch.baddbmm(self.gate_bias, torch.cat([embedded, h], -1), self.gate_weight)
        i, f, g, o = gates.chunk(4, -1)  # nn.LSTMCell's gate order
        c = torch.sigmoid(f).mul_(c).add_(torch.sigmoid(i).mul_(g.tanh_()))
        h = torch.sigmoid(o).mul_(torch.tanh(c))
        return h, c

    def codes(self, state: PairState) -> Tensor:
        """``[2, A, code_dim]`` agent codes (goal encoder's, collision encoder's)."""
        return torch.baddbmm(self.out_bias, state[0], self.out_weight)

    def warm(self, history: Tensor) -> tuple[PairState, Tensor]:
        """Zero the LSTMs and feed frames 1..7 of ``history`` ``[A, 8, 2]`` (absolute px).

        Returns the state and the origin (frame 0), as `rollout_windows` does on a dataset
        window: positions relative to the first frame, velocities by finite difference.
        """
        origin = history[:, 0]
        local = history - origin[:, None]
        velocity = torch.zeros_like(local)
        velocity[:, 1:] = torch.diff(history, dim=1) / self.dt
        state = self.initial_state(history.shape[0], history)
        for m in range(1, history.shape[1]):
            state = self.step(local[:, m], velocity[:, m], state)
        return state, origin


class NSPInference:
    """tau and k_nj from an `NSPModel`, with fused encoders and blocked decoders (no autograd)."""

    def __init__(self, model: NSPModel):
        self.config = model.config
        self.encoders = EncoderPair(model)
        goal, collision = model.goal, model.collision
        self._destination = InferenceMLP(goal.destination)
        self._goal_decoder = InferenceMLP(goal.decoder)
        self._neighbour = InferenceMLP(collision.neighbour)
        self._collision_decoder = InferenceMLP(collision.decoder)

    def tau(self, goal_code: Tensor, destination: Tensor) -> Tensor:
        """``[A]`` tau = tau_a sigmoid(.) + tau_b, s (paper eq. 4); destination p~_T in px."""

        def decode(code: Tensor, dest: Tensor) -> Tensor:
            return self._goal_decoder(torch.cat([code, self._destination(dest)], -1))

        raw = blocked_rows(decode, goal_code, destination).squeeze(-1)
        return torch.sigmoid(raw).mul_(self.config.tau_a).add_(self.config.tau_b)

    def k(self, collision_code: Tensor, pair_agent: Tensor, neighbour_state: Tensor) -> Tensor:
        """``[P]`` k_nj = k_a sigmoid(.) + k_b for real pairs only (paper eq. 5), px/s^2."""

        def decode(agent: Tensor, neighbour: Tensor) -> Tensor:
            code = torch.cat([collision_code[agent], self._neighbour(neighbour)], -1)
            return self._collision_decoder(code)

        raw = blocked_rows(decode, pair_agent, neighbour_state).squeeze(-1)
        return torch.sigmoid(raw).mul_(self.config.k_a).add_(self.config.k_b)
