"""The fused inference kernels agree with the trained modules they are built from."""

from __future__ import annotations

import pytest
import torch

from nsp_env.models import fused
from nsp_env.models.checkpoint import load_nsp
from nsp_env.models.config import NSPConfig
from nsp_env.models.fused import EncoderPair, NSPInference, blocked_rows
from nsp_env.models.networks import NSPModel
from nsp_env.models.registry import resolve_checkpoint


@pytest.fixture
def model() -> NSPModel:
    torch.manual_seed(0)
    return NSPModel(NSPConfig.for_dataset("sdd")).eval()


def _frames(n: int, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return 50 * torch.randn(n, 2, generator=g), 10 * torch.randn(n, 2, generator=g)


@pytest.mark.parametrize("n_agents", [7, fused.BLOCK_ROWS + 5])
def test_encoder_pair_matches_both_lstm_cells(model, n_agents):
    pair = EncoderPair(model)
    goal_enc, col_enc = model.goal.encoder, model.collision.encoder
    like = torch.zeros(1)
    g, c = goal_enc.initial_state(n_agents, like), col_enc.initial_state(n_agents, like)
    state = pair.initial_state(n_agents, like)
    with torch.no_grad():
        for step in range(3):
            position, velocity = _frames(n_agents, seed=step)
            g, c = goal_enc(position, velocity, g), col_enc(position, velocity, c)
            state = pair.step(position, velocity, state)
        codes = pair.codes(state)
        torch.testing.assert_close(state[0][0], g[0], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(state[1][1], c[1], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(codes[0], goal_enc.code(g), atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(codes[1], col_enc.code(c), atol=1e-5, rtol=1e-5)


def test_tau_and_k_match_the_networks(model):
    inference = NSPInference(model)
    n, p = 9, fused.BLOCK_ROWS + 11  # pairs span two blocks
    state = (torch.randn(n, 256), torch.randn(n, 256))
    destination, _ = _frames(n)
    g = torch.Generator().manual_seed(3)
    pair_agent = torch.randint(0, n, (p,), generator=g)
    neighbour = 30 * torch.randn(p, 4, generator=g)
    with torch.no_grad():
        tau = model.goal.tau(state, destination)
        k = model.collision.k(state, pair_agent, neighbour)
        code = model.goal.encoder.code(state)
        torch.testing.assert_close(inference.tau(code, destination), tau, atol=1e-5, rtol=1e-5)
        code = model.collision.encoder.code(state)
        torch.testing.assert_close(
            inference.k(code, pair_agent, neighbour), k, atol=1e-4, rtol=1e-5
        )


def test_blocked_rows_splits_and_joins():
    x = torch.arange(10.0)[:, None]
    calls = []

    def double(rows):
        calls.append(rows.shape[0])
        return 2 * rows

    torch.testing.assert_close(blocked_rows(double, x, block=4), 2 * x)
    assert calls == [4, 4, 2]


def test_bfloat16_inference_stays_within_bf16_rounding():
    """The opt-in bf16 products change tau and k_nj by about bf16's rounding, not more (on the
    shipped crowd model, with inputs at the scale of its training windows)."""
    model, _, _ = load_nsp(resolve_checkpoint("sdd_crowd"))
    exact, fast = NSPInference(model), NSPInference(model, precision="bfloat16")
    n, p = 40, 300  # 300 pairs: padded to 512 rows inside, then cut back
    g = torch.Generator().manual_seed(2)
    velocity = 30 * torch.randn(n, 2, generator=g)  # px/s, about 1 m/s
    position = 2 * velocity + 5 * torch.randn(n, 2, generator=g)  # px from the window origin
    state_exact = exact.encoders.initial_state(n, position)
    state_fast = fast.encoders.initial_state(n, position)
    for _ in range(4):
        state_exact = exact.encoders.step(position, velocity, state_exact)
        state_fast = fast.encoders.step(position, velocity, state_fast)
    assert state_fast[1].dtype == torch.float32  # the cell state stays float32
    # h in (-1, 1): rounding moves a few units far more than the rest (measured mean 7e-4).
    assert float((state_fast[0] - state_exact[0]).abs().mean()) < 5e-3
    pair_agent = torch.randint(0, n, (p,), generator=g)
    neighbour = torch.cat(
        [
            position[pair_agent] + 40 * torch.randn(p, 2, generator=g),
            30 * torch.randn(p, 2, generator=g),
        ],
        1,
    )
    codes_exact, codes_fast = exact.encoders.codes(state_exact), fast.encoders.codes(state_fast)
    tau_exact = exact.tau(codes_exact[0], position)
    tau_fast = fast.tau(codes_fast[0], position)
    k_exact = exact.k(codes_exact[1], pair_agent, neighbour)
    k_fast = fast.k(codes_fast[1], pair_agent, neighbour)
    assert tau_fast.dtype == k_fast.dtype == torch.float32
    assert k_fast.shape == (p,)
    torch.testing.assert_close(tau_fast, tau_exact, rtol=2e-2, atol=0)
    k_scale = model.config.k_a
    assert float((k_fast - k_exact).abs().max()) < 2e-2 * k_scale
    assert fast.k(codes_fast[1], pair_agent[:0], neighbour[:0]).shape == (0,)


def test_unknown_precision_is_named(model):
    with pytest.raises(ValueError, match="unknown network precision 'float16'.*bfloat16"):
        NSPInference(model, precision="float16")


def test_bfloat16_warns_where_the_cpu_would_emulate_it(model, monkeypatch):
    monkeypatch.setattr(fused, "_native_bf16", lambda: False)
    with pytest.warns(RuntimeWarning, match="emulated there and run slower"):
        NSPInference(model, precision="bfloat16")
