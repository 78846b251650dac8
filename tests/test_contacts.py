"""Disc contacts (pymunk) against the O(N^2) reference, and the R_col ledger."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nsp_env.physics.contacts import (
    ContactDetector,
    ContactLedger,
    ContactMode,
    brute_force_contacts,
)

R = 15.0


def _crowd(seed: int, b: int, n: int, box: float = 600.0, p_dead: float = 0.0):
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(b, n, 2, generator=g) * box
    alive = torch.rand(b, n, generator=g) >= p_dead
    return pos, alive


# ------------------------------------------------------------------------------- SENSE


@pytest.mark.parametrize("mode", ["sense", "resolve"])
@pytest.mark.parametrize("seed,n", [(0, 50), (1, 120), (2, 200), (3, 300)])
def test_detect_matches_brute_force(seed: int, n: int, mode: str) -> None:
    pos, alive = _crowd(seed, 2, n)
    det = ContactDetector(2, n, R, mode=mode)
    got = det.detect(pos, alive)
    ref = brute_force_contacts(pos, alive, R)
    assert ref.shape[0] > 0  # the box is dense enough to have contacts
    assert got.dtype == torch.int64 and got.shape[1] == 3
    assert torch.equal(got, ref)
    assert bool((got[:, 1] < got[:, 2]).all())
    # stays exact on later calls with moved agents (no stale arbiters, no drift)
    for step in range(3):
        pos = pos + torch.randn(pos.shape, generator=torch.Generator().manual_seed(step)) * 5
        assert torch.equal(det.detect(pos, alive), brute_force_contacts(pos, alive, R))


def test_output_sorted_and_float64_input() -> None:
    pos, alive = _crowd(7, 2, 150)
    det = ContactDetector(2, 150, R)
    got = det.detect(pos.double(), alive)
    key = (got[:, 0] * 150 + got[:, 1]) * 150 + got[:, 2]
    assert bool((key[1:] > key[:-1]).all())
    assert torch.equal(got, brute_force_contacts(pos, alive, R))


def test_per_agent_radii() -> None:
    n = 200
    pos, alive = _crowd(11, 2, n)
    radii = np.random.default_rng(0).uniform(5.0, 25.0, size=n)
    det = ContactDetector(2, n, radii)
    ref = brute_force_contacts(pos, alive, radii)
    assert torch.equal(det.detect(pos, alive), ref)
    # [B, N] radii too
    radii_bn = np.random.default_rng(1).uniform(5.0, 25.0, size=(2, n))
    det2 = ContactDetector(2, n, radii_bn)
    assert torch.equal(det2.detect(pos, alive), brute_force_contacts(pos, alive, radii_bn))


def test_dead_agents_excluded() -> None:
    n = 200
    pos, alive = _crowd(5, 2, n, p_dead=0.3)
    pos[~alive] = float("nan")  # dead agents' positions are never used
    det = ContactDetector(2, n, R)
    got = det.detect(pos, alive)
    assert torch.equal(got, brute_force_contacts(pos, alive, R))
    assert bool(alive[got[:, 0], got[:, 1]].all() and alive[got[:, 0], got[:, 2]].all())
    # everyone dead -> nothing; revived -> found again
    assert det.detect(pos, torch.zeros_like(alive)).shape == (0, 3)
    pos2, _ = _crowd(5, 2, n)
    all_alive = torch.ones_like(alive)
    assert torch.equal(det.detect(pos2, all_alive), brute_force_contacts(pos2, all_alive, R))


def test_touching_is_not_contact() -> None:
    pos = torch.tensor([[[100.0, 100.0], [130.0, 100.0], [200.0, 200.0], [229.5, 200.0]]])
    alive = torch.ones(1, 4, dtype=torch.bool)
    for mode in ContactMode:
        det = ContactDetector(1, 4, R, mode=mode)
        got = det.detect(pos, alive)  # distance exactly 2r = 30 -> no; 29.5 -> yes
        assert got.tolist() == [[0, 2, 3]]
        assert torch.equal(got, brute_force_contacts(pos, alive, R))


def test_shape_errors() -> None:
    det = ContactDetector(2, 50, R)
    msg = r"positions must be \[B, N, 2\] = \[2, 50, 2\], got \[50, 2\]"
    with pytest.raises(ValueError, match=msg):
        det.detect(torch.zeros(50, 2), torch.ones(2, 50, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"alive must be \[B, N\] = \[2, 50\]"):
        det.detect(torch.zeros(2, 50, 2), torch.ones(50, dtype=torch.bool))
    with pytest.raises(ValueError, match="bool"):
        det.detect(torch.zeros(2, 50, 2), torch.ones(2, 50))
    with pytest.raises(ValueError, match="radius_px"):
        ContactDetector(2, 50, np.ones(49))
    with pytest.raises(ValueError, match="mode"):
        ContactDetector(2, 50, R, mode="bounce")
    with pytest.raises(ValueError, match="resolve"):
        det.resolve(*(torch.zeros(2, 50, 2),) * 3, torch.ones(2, 50, dtype=torch.bool), 0.1)


# ------------------------------------------------------------------------------- RESOLVE


def test_resolve_non_penetration_and_free_disc() -> None:
    det = ContactDetector(2, 3, R, mode="resolve")
    p_old = torch.tensor([[[100.0, 100.0], [140.0, 100.0], [400.0, 400.0]]]).repeat(2, 1, 1)
    vel = torch.tensor([[[100.0, 0.0], [-100.0, 0.0], [12.5, -20.0]]]).repeat(2, 1, 1)
    alive = torch.ones(2, 3, dtype=torch.bool)
    alive[1, 1] = False  # env 1: the partner is dead, so disc 0 passes through its place
    dt = 0.1
    for _ in range(5):
        p_new = p_old + dt * vel
        pos, v, pairs = det.resolve(p_old, p_new, vel, alive, dt)
        gap = torch.linalg.norm(pos[0, 1] - pos[0, 0])
        assert gap > 2 * R - 0.5  # not overlapping by more than 0.5 px
        assert torch.equal(pos[:, 2], p_new[:, 2])  # the free disc moves exactly p + dt v
        assert torch.equal(v[:, 2], vel[:, 2])
        assert torch.equal(pos[1], p_new[1]) and torch.equal(v[1], vel[1])  # no partner
        assert bool((pairs[:, 0] == 0).all())
        p_old, vel = pos, v
    # head-on, equal masses, inelastic: both stop, touching (not overlapping) at rest
    assert torch.allclose(vel[0, :2], torch.zeros(2, 2), atol=1e-6)
    assert 2 * R <= float(torch.linalg.norm(p_old[0, 1] - p_old[0, 0])) < 2 * R + 0.01
    assert pairs.shape == (0, 3)  # resting at distance >= 2r is not a contact


def test_resolve_reports_resolved_collisions() -> None:
    det = ContactDetector(1, 2, R, mode="resolve")
    p_old = torch.tensor([[[0.0, 0.0], [40.0, 0.0]]])
    vel = torch.tensor([[[100.0, 0.0], [-100.0, 0.0]]])
    alive = torch.ones(1, 2, dtype=torch.bool)
    _, _, pairs = det.resolve(p_old, p_old + 0.1 * vel, vel, alive, 0.1)
    assert pairs.tolist() == [[0, 0, 1]]


def test_resolve_crowd_reduces_overlap() -> None:
    n = 150
    pos, alive = _crowd(3, 2, n, box=500.0)
    det = ContactDetector(2, n, R, mode="resolve", iterations=20)
    vel = torch.zeros_like(pos)
    before = brute_force_contacts(pos, alive, R).shape[0]
    for _ in range(10):
        pos, vel, _ = det.resolve(pos, pos + 0.1 * vel, vel, alive, 0.1)
    after = brute_force_contacts(pos, alive, R - 0.5).shape[0]
    assert before > 0 and after < before // 10


# ------------------------------------------------------------------------------- ledger


def test_ledger_counts_once_and_resets_per_env() -> None:
    led = ContactLedger(2, 5)
    led.record(torch.tensor([[0, 1, 2], [1, 0, 4]]))
    led.record(torch.tensor([[0, 2, 1], [0, 1, 2], [0, 3, 4]]))  # (2, 1) == (1, 2)
    led.record(torch.empty(0, 3, dtype=torch.int64))
    assert led.pair_counts.tolist() == [2, 1]
    assert led.colliding_agents().tolist() == [
        [False, True, True, True, True],
        [True, False, False, False, True],
    ]
    led.reset(torch.tensor([True, False]))
    assert led.pair_counts.tolist() == [0, 1]
    led.record(torch.tensor([[0, 0, 1]]))
    assert led.pair_counts.tolist() == [1, 1]
    led.reset()
    assert led.pair_counts.tolist() == [0, 0]
    assert not bool(led.colliding_agents().any())
    with pytest.raises(ValueError, match="pairs"):
        led.record(torch.tensor([[0, 1, 1]]))
    with pytest.raises(ValueError, match="pairs"):
        led.record(torch.tensor([0, 1, 2]))


def test_collision_rate_hand_checked() -> None:
    led = ContactLedger(3, 4)
    led.record(torch.tensor([[0, 0, 1], [0, 2, 3], [1, 0, 1]]))
    rate = led.collision_rate(torch.tensor([4, 4, 1]))
    assert torch.allclose(rate, torch.tensor([2 / 6, 1 / 6, 0.0]))
    assert torch.allclose(led.collision_rate(4), torch.tensor([2 / 6, 1 / 6, 0.0]))
    assert led.collision_rate(0).tolist() == [0.0, 0.0, 0.0]


def test_ledger_over_window_with_detector() -> None:
    """Pairs that touch at any step of the window count once (min_t distance < 2r)."""
    n = 100
    det = ContactDetector(2, n, R)
    led = ContactLedger(2, n)
    pos, alive = _crowd(9, 2, n)
    steps = [pos + 3.0 * t for t in range(4)]  # rigid translation: same pairs every step
    for p in steps:
        led.record(det.detect(p, alive))
    ref = brute_force_contacts(pos, alive, R)
    assert led.pair_counts.tolist() == torch.bincount(ref[:, 0], minlength=2).tolist()
    assert torch.equal(led.pairs, ref)


@pytest.mark.parametrize("n", [2, 21, 48])
def test_dense_small_crowd_detection_equals_the_pymunk_path(n: int, monkeypatch) -> None:
    """N <= DENSE_MAX_AGENTS tests all pairs directly; pymunk's broadphase gives the same."""
    import nsp_env.physics.contacts as contacts

    pos, alive = _crowd(7, 3, n)
    alive[1, 0] = False
    det = ContactDetector(3, n, R)
    dense = det.detect(pos, alive)
    assert torch.equal(dense, brute_force_contacts(pos, alive, R))
    monkeypatch.setattr(contacts, "DENSE_MAX_AGENTS", 0)
    assert torch.equal(ContactDetector(3, n, R).detect(pos, alive), dense)
