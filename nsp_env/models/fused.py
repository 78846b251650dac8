"""Inference kernels for simulating with the NSP networks: both encoders in one op, blocked MLPs.

Simulation runs the Goal- and Collision-Network encoders on the same input (p~, v) every step.
`EncoderPair` stacks their weights so that one step of both is one embedding matmul, one batched
matmul for both LSTM gate sets (input and hidden weights and the bias concatenated, K = E + H + 1)
and one set of pointwise gate ops, instead of two `nn.LSTMCell` calls of two matmuls each. Large
batches are processed in row blocks (`blocked_rows`) so that activations stay a few MB: one
[16k, 512] float32 activation is 32 MB, which glibc maps and unmaps on every allocation, and the
page faults then cost more than the arithmetic.

The weights are copied from the trained modules at construction (inference only; training uses
the modules themselves). Results match the modules to float32 rounding (tests check 1e-5).

``precision="bfloat16"`` (opt-in) runs the matrix products of the LSTM gates and the MLPs in
bfloat16: their weights are stored in bf16 and their inputs rounded to it. The 2- and 4-input
first layers (whose bf16 kernels cost more in call overhead than they save), the LSTM cell
state, the gate nonlinearities and the outputs (tau, k_nj) stay float32. On CPUs with AMX or
AVX512-BF16 the large products ran 2.7-5x faster here (the 512 x 256 decoder layer on 200 rows
to the gate product); elsewhere bf16 is emulated and slower. theta moves by about bf16's
rounding (docs/performance.md has the measured effect).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import torch
from torch import Tensor, nn

from nsp_env.models.networks import AgentEncoder, NSPModel

#: Rows per block: keeps the widest activation (rows x 1024 gates, x 2 encoders) under 16 MB.
BLOCK_ROWS = 2048

#: (h, c), each ``[2, A, H]``: index 0 is the Goal-Network encoder, 1 the Collision-Network's.
PairState = tuple[Tensor, Tensor]

#: Matrix-product precisions of the inference kernels, by name.
PRECISIONS = {"float32": torch.float32, "bfloat16": torch.bfloat16}

#: Products with at least this many weights (in x out) run in the chosen precision: all but the
#: 2- and 4-input embeddings, whose bf16 oneDNN call costs about 35 us against 7 us in float32
#: (200 x 4 x 64). Keeping whole MLPs in one dtype avoids converting their activations.
LARGE_PRODUCT = 512


def precision_dtype(precision: str) -> torch.dtype:
    """The torch dtype of a ``precision`` name, with an error that lists the choices."""
    if precision not in PRECISIONS:
        raise ValueError(
            f"unknown network precision {precision!r}; choose one of {', '.join(PRECISIONS)}"
        )
    if PRECISIONS[precision] == torch.bfloat16 and not _native_bf16():
        warnings.warn(
            "network_precision='bfloat16' on a CPU without AMX or AVX512-BF16: the bf16 "
            "products are emulated there and run slower than float32; use 'float32'",
            RuntimeWarning,
            stacklevel=3,
        )
    return PRECISIONS[precision]


def _native_bf16() -> bool:
    """Whether this CPU multiplies bf16 matrices natively (AMX tiles or AVX512-BF16)."""
    cpu = torch.cpu
    checks = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(getattr(cpu, name, lambda: False)() for name in checks)


def blocked_rows(fn: Callable[..., Tensor], *rows: Tensor, block: int = BLOCK_ROWS) -> Tensor:
    """``fn(*rows)`` on row blocks of the ``[R, ...]`` tensors, concatenated (one call if small)."""
    if rows[0].shape[0] <= block:
        return fn(*rows)
    parts = zip(*(r.split(block) for r in rows), strict=True)
    return torch.cat([fn(*part) for part in parts])


class InferenceMLP:
    """The forward of a Linear/ReLU `nn.Sequential` with in-place ReLUs (no autograd).

    Holds the layers' weights (not closures), so simulators that use it pickle and deep-copy.
    Each layer is (weight, bias, dtype to cast its input to or None, ReLU after it): in float32
    no layer casts, so the hot path runs one ``linear`` and one ``relu_`` per layer and nothing
    else (a no-op ``.to`` is still a dispatched ATen call, about 1.5 us).
    """

    def __init__(self, layers: nn.Sequential, dtype: torch.dtype = torch.float32):
        self.steps: list[tuple[Tensor, Tensor, torch.dtype | None, bool]] = []
        previous = torch.float32  # the network's input dtype
        for m in layers:
            if isinstance(m, nn.Linear):
                large = m.in_features * m.out_features >= LARGE_PRODUCT
                layer_dtype = dtype if large else torch.float32
                cast = layer_dtype if layer_dtype != previous else None
                weight, bias = m.weight.detach().to(layer_dtype), m.bias.detach().to(layer_dtype)
                self.steps.append((weight, bias, cast, False))
                previous = layer_dtype
            elif isinstance(m, nn.ReLU) and self.steps:
                w, b, cast, _ = self.steps[-1]
                self.steps[-1] = (w, b, cast, True)
            else:
                raise TypeError(f"InferenceMLP takes Linear and ReLU layers, got {m!r}")
        self.out_cast = torch.float32 if previous != torch.float32 else None

    def __call__(self, x: Tensor) -> Tensor:
        """The float32 output (each layer's input is rounded to that layer's dtype)."""
        linear = torch.nn.functional.linear
        for weight, bias, cast, relu in self.steps:
            y = linear(x if cast is None else x.to(cast), weight, bias)
            x = y.relu_() if relu else y
        return x if self.out_cast is None else x.to(self.out_cast)


def _gate_matrix(cell: nn.LSTMCell) -> Tensor:
    """``[E + H + 1, 4H]``: [W_ih, W_hh, b_ih + b_hh] transposed, gate columns reordered from
    nn.LSTMCell's (i, f, g, o) to (i, f, o, 2 g) (see `EncoderPair`)."""
    rows = torch.cat([cell.weight_ih, cell.weight_hh, (cell.bias_ih + cell.bias_hh)[:, None]], 1)
    i, f, g, o = rows.chunk(4, 0)
    return torch.cat([i, f, o, 2.0 * g], 0).T.contiguous()


class EncoderPair:
    """The two agent encoders of an `NSPModel` stepped together (paper Fig. 2, spec 2.1-2.2)."""

    def __init__(self, model: NSPModel, dtype: torch.dtype = torch.float32):
        encoders: tuple[AgentEncoder, AgentEncoder] = (model.goal.encoder, model.collision.encoder)
        with torch.no_grad():
            embed = [e.embed[0] for e in encoders]
            # x [A, 4] @ [4, 2E] -> both embeddings at once.
            self.embed_weight = torch.cat([m.weight for m in embed]).T.contiguous()
            self.embed_bias = torch.cat([m.bias for m in embed])
            # [e, h, 1] [2, A, E + H + 1] @ [2, E + H + 1, 4H]: input and hidden gate weights
            # stacked with the summed biases as a last row (a bias operand would be broadcast
            # into the output first: a full extra pass over the [2, A, 4H] gates, 18 % of the
            # product at A = 2048). Gates are reordered from nn.LSTMCell's (i, f, g, o) to
            # (i, f, o, g) with the g rows doubled, so that one in-place sigmoid over the
            # contiguous gate block gives sigma(i), sigma(f), sigma(o) and tanh(g) =
            # 2 sigma(2 g) - 1 (a tanh on a strided [2, 200, 256] gate slice took 0.16 ms,
            # 5x the 0.03 ms on a contiguous block).
            self.gate_weight = torch.stack([_gate_matrix(e.cell) for e in encoders]).to(dtype)
            self.out_weight = torch.stack([e.out.weight.T for e in encoders]).contiguous()
            self.out_bias = torch.stack([e.out.bias for e in encoders]).unsqueeze(1)
        self.dtype = dtype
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
        ones = embedded.new_ones(2, embedded.shape[1], 1)  # multiplies the bias row
        inputs = torch.cat([embedded, h, ones], -1)
        if self.dtype == torch.float32:  # no casts on the float32 path (each is an ATen call)
            gates = torch.bmm(inputs, self.gate_weight)
        else:
            gates = torch.bmm(inputs.to(self.dtype), self.gate_weight).float()
        i, f, o, g = gates.sigmoid_().chunk(4, -1)  # g holds sigma(2 g)
        c = g.mul(2.0).sub_(1.0).mul_(i).addcmul_(f, c)  # f c + i tanh(g)
        h = torch.tanh(c).mul_(o)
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

    def __init__(self, model: NSPModel, precision: str = "float32"):
        self.config = model.config
        self.precision = precision
        dtype = precision_dtype(precision)
        self.encoders = EncoderPair(model, dtype)
        goal, collision = model.goal, model.collision
        self._destination = InferenceMLP(goal.destination, dtype)
        self._goal_decoder = InferenceMLP(goal.decoder, dtype)
        self._neighbour = InferenceMLP(collision.neighbour, dtype)
        self._collision_decoder = InferenceMLP(collision.decoder, dtype)
        # oneDNN builds (JIT-compiles, about 3 ms) a bf16 kernel for every new matrix shape, and
        # the number of pairs changes every step: pad it to a multiple of this so shapes repeat.
        self._pair_rows = 256 if dtype == torch.bfloat16 else 1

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

        n_pairs = pair_agent.shape[0]
        extra = -n_pairs % self._pair_rows
        if extra:  # padded rows use agent 0 and are dropped below
            pair_agent = torch.nn.functional.pad(pair_agent, (0, extra))
            neighbour_state = torch.nn.functional.pad(neighbour_state, (0, 0, 0, extra))
        raw = blocked_rows(decode, pair_agent, neighbour_state)[:n_pairs].squeeze(-1)
        return torch.sigmoid(raw).mul_(self.config.k_a).add_(self.config.k_b)
