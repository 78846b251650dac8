"""The density experiment: protocol bookkeeping and determinism."""

from __future__ import annotations

import pytest

from nsp_env.experiments.density import DensityProtocol, run_density_cell, summarise


def test_cell_is_deterministic_and_counts_intervals() -> None:
    a = run_density_cell("corridor", 30, "sf25", seed=1)
    b = run_density_cell("corridor", 30, "sf25", seed=1)
    c = run_density_cell("corridor", 30, "sf25", seed=2)
    assert a["rates_percent"] == b["rates_percent"]
    assert a["colliding_pairs"] == b["colliding_pairs"]
    assert len(a["rates_percent"]) == 3
    assert a["agents_scored"][0] == 30  # nobody has crossed the corridor within 8 s
    for rate, pairs, n in zip(
        a["rates_percent"], a["colliding_pairs"], a["agents_scored"], strict=True
    ):
        assert rate == pytest.approx(100.0 * pairs / (n * (n - 1) / 2), rel=1e-6)
    assert c["seed"] == 2 and len(c["rates_percent"]) == 3


def test_summary_mean_and_spread() -> None:
    cells = [
        {
            "scene": "s",
            "agents": 10,
            "model": "m",
            "rates_percent": [1.0, 2.0, 3.0],
            "avg_percent": 2.0,
        },
        {
            "scene": "s",
            "agents": 10,
            "model": "m",
            "rates_percent": [3.0, 2.0, 1.0],
            "avg_percent": 2.0,
        },
    ]
    (row,) = summarise(cells)
    assert row["mean_percent"] == [2.0, 2.0, 2.0, 2.0]
    assert row["std_percent"] == [1.0, 0.0, 1.0, 0.0]


def test_protocol_defaults_follow_the_paper() -> None:
    p = DensityProtocol()
    assert p.duration_s == 30.0 and p.intervals_s == (0.0, 4.0, 8.0)
    assert p.interval_frames == 20 and p.scored_frames == 12


def test_window_collision_pairs_is_the_ledger_predicate() -> None:
    import torch

    from nsp_env.metrics import window_collision_pairs

    def count(p, alive=None):
        return int(window_collision_pairs(p, alive, 2.0).sum())

    # Radius 1: pair (0, 1) at distance 1.5 overlaps; (1, 2) touches (distance 2) only.
    p = torch.tensor([[[0.0, 0.0], [1.5, 0.0], [3.5, 0.0], [10.0, 0.0]]])
    assert count(p) == 1
    moved = p.clone()
    moved[0, 3] = torch.tensor([3.6, 0.0])  # (2, 3) overlap in a second frame
    assert count(torch.cat([p, moved])) == 2
    alive = torch.tensor([[True, True, True, True], [True, True, True, False]])
    assert count(torch.cat([p, moved]), alive) == 1


def test_small_discs_at_full_scale_reproduce_the_pymunk_ledger() -> None:
    """The positional score at discs r counts exactly the pairs of the pymunk contact ledger
    (same frames, same agents), so the small-disc score differs from it only by the radius."""
    full = DensityProtocol(small_disc_scale=1.0)
    for model, n in (("sf25", 60), ("cv", 40)):
        cell = run_density_cell("plaza", n, model, seed=3, protocol=full)
        assert sum(cell["colliding_pairs"]) > 0  # the check would be empty otherwise
        assert cell["small_disc"]["colliding_pairs"] == cell["colliding_pairs"]
        assert cell["small_disc"]["rates_percent"] == pytest.approx(cell["rates_percent"])
    half = run_density_cell("plaza", 60, "sf25", seed=3)
    assert half["small_disc"]["scale"] == 0.5
    assert half["small_disc"]["colliding_pairs"] <= half["colliding_pairs"]
    assert "small_disc" not in run_density_cell(
        "plaza", 10, "sf25", 3, DensityProtocol(small_disc_scale=0.0)
    )


def test_open_loop_cell_scores_predicted_frames() -> None:
    import torch

    from nsp_env.experiments.density import simulated_frames
    from nsp_env.metrics import window_collision_pairs

    protocol = DensityProtocol(intervals_s=(0.0, 1.6))
    a = run_density_cell("corridor", 20, "cv", seed=4, protocol=protocol, mode="open", crowd="sf25")
    b = run_density_cell("corridor", 20, "cv", seed=4, protocol=protocol, mode="open", crowd="sf25")
    assert a["mode"] == "open" and a["crowd"] == "sf25"
    assert a["rates_percent"] == b["rates_percent"] and len(a["rates_percent"]) == 2
    # Recompute interval (1) by hand: constant velocity from the 8th simulated frame.
    run = simulated_frames("corridor", 20, "sf25", 4, 4 + 19, protocol.band_m)
    who = run["alive"][7]
    last, step = run["positions"][7, who], run["positions"][7, who] - run["positions"][6, who]
    future = last[None] + step[None] * torch.arange(1, 13).view(-1, 1, 1)
    m = int(window_collision_pairs(future, None, 2 * run["radius_px"]).sum())
    n = int(who.sum())
    assert a["colliding_pairs"][0] == m and a["agents_scored"][0] == n
    assert a["rates_percent"][0] == pytest.approx(100.0 * m / (n * (n - 1) / 2))


def test_closed_loop_policy_and_table_labels_modes() -> None:
    from nsp_env.experiments.density import format_density_table

    protocol = DensityProtocol(intervals_s=(0.0,), duration_s=8.0)
    closed = run_density_cell("corridor", 15, "cv", seed=0, protocol=protocol)
    opened = run_density_cell("corridor", 15, "cv", 0, protocol, mode="open", crowd="sf25")
    assert closed["mode"] == "closed" and len(closed["rates_percent"]) == 1
    table = format_density_table(summarise([closed, opened]))
    assert "| corridor | 15 | cv | closed |" in table
    header, rule = table.splitlines()[:2]  # one interval: one interval column
    assert "| (1) % | avg % |" in header and "(2) %" not in header.split("paper")[0]
    assert header.count("|") == rule.count("|")
    assert "| corridor | 15 | cv | open (sf25 crowd) |" in table
    with pytest.raises(ValueError, match="not a predictor"):
        run_density_cell("corridor", 15, "sf25", 0, protocol, mode="open")


def test_density_scene_is_cached_by_name() -> None:
    from nsp_env.experiments.density import density_scene_by_name

    a = density_scene_by_name("corridor", 4.0)
    assert density_scene_by_name("corridor", 4.0) is a
    assert density_scene_by_name("corridor", 3.0) is not a
