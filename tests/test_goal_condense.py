"""Test-time sampling (`nsp_env.goals.condense`): weighted batched k-means against Lloyd's
algorithm by hand, and the reason it exists: K condensed goals cover a distribution better than
K draws from it."""

from __future__ import annotations

import pytest
import torch

from nsp_env.goals.condense import condense_walkable, kmeans, snap_to_walkable


def test_kmeans_finds_separated_clusters() -> None:
    g = torch.Generator().manual_seed(0)
    a = torch.randn(50, 2, generator=g) * 0.1
    b = torch.randn(50, 2, generator=g) * 0.1 + torch.tensor([10.0, 0.0])
    points = torch.cat([a[:1], b[:1], a[1:], b[1:]])[None]  # first two points seed both clusters
    centres = kmeans(points, 2, 10)[0]
    centres = centres[centres[:, 0].argsort()]
    assert torch.allclose(centres, torch.tensor([[0.0, 0.0], [10.0, 0.0]]), atol=0.1)


def test_zero_weight_points_pull_no_centre() -> None:
    points = torch.tensor([[[0.0, 0.0], [5.0, 0.0], [1.0, 0.0], [100.0, 0.0]]])
    weights = torch.tensor([[1.0, 1.0, 1.0, 0.0]])
    centres = kmeans(points, 2, 5, weights)[0]
    # {0, 1} and {5}; the far point joins 5's cluster but weighs nothing.
    torch.testing.assert_close(centres, torch.tensor([[0.5, 0.0], [5.0, 0.0]]))
    unweighted = kmeans(points, 2, 5)[0]
    assert unweighted[1, 0] > 50  # without weights it drags its cluster away


def test_condense_keeps_to_walkable_candidates() -> None:
    candidates = torch.tensor([[[50.0, 0.0]], [[0.0, 0.0]], [[2.0, 0.0]], [[10.0, 0.0]]])
    walkable = torch.tensor([[False], [True], [True], [True]])
    goals = condense_walkable(candidates, walkable, 2, 5)
    torch.testing.assert_close(goals[:, 0], torch.tensor([[1.0, 0.0], [10.0, 0.0]]))
    # Fewer walkable candidates than goals: all of them are clustered, walkable first.
    few = condense_walkable(candidates, torch.tensor([[False], [True], [False], [False]]), 2, 0)
    torch.testing.assert_close(few[:, 0], torch.tensor([[0.0, 0.0], [50.0, 0.0]]))
    with pytest.raises(ValueError, match="asked for 5 goals from 4 candidates"):
        condense_walkable(candidates, walkable, 5, 1)


def test_condensed_goals_cover_a_distribution_better_than_draws() -> None:
    """Best-of-20 error to a truth drawn from the same 2-D Gaussian: 20 k-means centres of 500
    draws beat 20 plain draws (the expected-distance argument behind Y-net's trick)."""
    g = torch.Generator().manual_seed(0)
    agents, k = 400, 20
    draws = torch.randn(500, agents, 2, generator=g)
    truth = torch.randn(agents, 2, generator=g)
    walkable = torch.ones(500, agents, dtype=torch.bool)
    condensed = condense_walkable(draws, walkable, k, 10)

    def best_of_k(goals: torch.Tensor) -> float:
        return float((goals - truth).norm(dim=-1).amin(0).mean())

    assert best_of_k(condensed) < 0.85 * best_of_k(draws[:k])


def test_snap_moves_only_goals_off_the_walkable_cells() -> None:
    goals = torch.tensor([[[0.0, 0.0], [5.0, 5.0]], [[9.0, 0.0], [6.0, 5.0]]])  # [k 2, A 2]
    goal_walkable = torch.tensor([[True, False], [False, False]])
    candidates = torch.tensor([[[1.0, 0.0], [0.0, 0.0]], [[8.0, 0.0], [7.0, 7.0]]])  # [C 2, A 2]
    walkable = torch.tensor([[True, False], [False, False]])  # pedestrian 1: none walkable
    snapped = snap_to_walkable(goals, goal_walkable, candidates, walkable)
    # (9, 0) goes to the nearest *walkable* candidate (1, 0), not to the closer (8, 0).
    want = torch.tensor([[[0.0, 0.0], [5.0, 5.0]], [[1.0, 0.0], [6.0, 5.0]]])
    torch.testing.assert_close(snapped, want)
