"""The compiled (numba) F_env equals the torch reference (nsp_env.physics._compiled)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch

from nsp_env.physics.environment import ObstacleField

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("numba") is None, reason="numba not installed (the torch path runs)"
)


def _field(weak: bool) -> ObstacleField:
    g = np.random.default_rng(0)
    obstacle = g.random((120, 160)) < 0.05
    obstacle[40:60, 50:90] = True
    weak_mask = (g.random((120, 160)) < 0.05) & ~obstacle if weak else np.zeros_like(obstacle)
    return ObstacleField(obstacle, weak_mask)


@pytest.mark.parametrize("weak", [False, True])
@pytest.mark.parametrize("k_per_agent", [False, True])
def test_numba_f_env_matches_the_torch_reference(weak: bool, k_per_agent: bool) -> None:
    field = _field(weak)
    g = torch.Generator().manual_seed(1)
    # Agents on and off the map; a third of the velocity components exactly zero (the half-box).
    pos = torch.rand(3, 400, 2, generator=g) * torch.tensor([180.0, 140.0]) - 10.0
    vel = 30 * torch.randn(3, 400, 2, generator=g)
    vel[torch.rand(3, 400, 2, generator=g) < 0.33] = 0.0
    k = 40 + 50 * torch.rand(3, 400, generator=g) if k_per_agent else torch.tensor(65.0)
    out = {}
    for backend in ("torch", "numba"):
        field.backend = backend
        out[backend] = field.repulsion(pos, vel, k, r_env=12.0, lambda_weak=0.3)
    assert out["torch"].abs().max() > 0  # the comparison has work
    # Same float32 arithmetic in the same order: equal (1e-5 relative allowed for other CPUs).
    torch.testing.assert_close(out["numba"], out["torch"], rtol=1e-5, atol=1e-6)


def test_numba_backend_refuses_what_it_cannot_run() -> None:
    field = _field(False)
    field.backend = "numba"
    pos = torch.full((1, 2, 2), 30.0, dtype=torch.float64)
    with pytest.raises(ValueError, match="float32 CPU"):
        field.repulsion(pos, torch.zeros_like(pos), 65.0, 12.0, 0.3)
    field.backend = "auto"  # falls back to the reference for float64
    assert field.repulsion(pos, torch.zeros_like(pos), 65.0, 12.0, 0.3).dtype == torch.float64
