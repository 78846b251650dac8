"""Realism against the data (nsp_env.experiments.realism): statistics, entries, replay = data."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from nsp_env.datasets.neighbours import AgentTable
from nsp_env.env import CrowdConfig, CrowdSimulator
from nsp_env.errors import ConfigError
from nsp_env.experiments import realism
from nsp_env.routes import RouteConfig
from nsp_env.routes.grid import build_grid
from nsp_env.scenes.builtin import FLOOR, FLOOR_WALL_LABELS
from nsp_env.scenes.scene import Scene
from nsp_env.scenes.sdd import SDD_GRASS, SDD_LABELS, SDD_ROAD, SDD_TREE, SDD_WALKWAY


def _scene(labels: np.ndarray, specs=SDD_LABELS) -> Scene:
    everywhere = np.ones(labels.shape, dtype=bool)
    return Scene("test/realism", labels, specs, 0.04, everywhere, everywhere, agent_radius_px=7.5)


def test_w1_of_identical_samples_is_zero_and_of_a_shift_is_the_shift():
    rng = np.random.default_rng(0)
    a = rng.normal(1.2, 0.3, 500).tolist()
    assert realism._w1(a, a) == 0.0
    assert realism._w1(a, [x + 0.25 for x in a]) == pytest.approx(0.25)


def test_terrain_occupancy_of_a_known_track():
    """100 px walkway, 50 px road, 50 px lawn, 50 px of trees, left to right; a track at 5 px
    per frame across all of it spends 20 / 10 / 10 / 10 frames on each."""
    labels = np.full((40, 250), SDD_WALKWAY, dtype=np.uint8)
    labels[:, 100:150] = SDD_ROAD
    labels[:, 150:200] = SDD_GRASS
    labels[:, 200:] = SDD_TREE
    scene = _scene(labels)
    x = 2.5 + 5.0 * np.arange(50)
    positions = np.stack([x, np.full(50, 20.0)], -1)[:, None]  # [50, 1, 2]
    present = np.ones((50, 1), dtype=bool)
    present[-5:] = False  # gone for the last 5 trees frames
    counts = realism.terrain_counts(scene, positions, present)
    assert counts.tolist() == [20, 10, 10, 5]
    lut = realism.terrain_categories(_scene(np.full((4, 4), FLOOR, np.uint8), FLOOR_WALL_LABELS))
    assert realism.TERRAINS[lut[FLOOR]] == "walkway"


def test_speed_nearest_neighbour_collisions_and_stuck_on_synthetic_frames():
    dt, mpp = 0.4, 0.04
    f = 30
    # Agent 0 walks 1 m/s along x; agent 1 stands 2 m away (then leaves); agent 2 absent.
    p = np.zeros((f, 3, 2))
    p[:, 0, 0] = np.arange(f) * (1.0 * dt / mpp)
    p[:, 1] = [0.0, 50.0]
    present = np.ones((f, 3), dtype=bool)
    present[20:, 1] = False
    present[:, 2] = False
    speeds = realism.speeds_mps(p, present, mpp, dt)
    assert np.allclose(speeds[speeds > 0.5], 1.0) and (speeds < 0.5).sum() == 19
    nn = realism.nearest_neighbour_m(p, present, mpp)
    assert len(nn) == 40 and nn.min() == pytest.approx(2.0)  # 20 frames x 2 agents
    # Closer than 3 m (the threshold 2r) at frames 0-5; frame 0 is in no window.
    windows = realism.collision_windows(p, present, 3.0 / mpp)
    assert windows == [(1, 2), (0, 2)]  # frames 1-12: close at frames 1-5; 13-24: apart
    stuck, eligible = realism.stuck_flags(p, present, mpp, dt, realism.StuckConfig())
    assert (stuck, eligible) == (0, 1)  # the stander leaves before 10 s: not eligible


def test_link_segments_joins_consecutive_trajnet_segments():
    # Segment 7 (t 0-2) continues as segment 9 (t 3-5); segment 8 starts at t 3 far away.
    time = np.array([0, 1, 2, 3, 4, 5, 3, 4])
    track = np.array([7, 7, 7, 9, 9, 9, 8, 8])
    xy = np.array([[0, 0], [1, 0], [2, 0], [3.1, 0], [4, 0], [5, 0], [50, 50], [51, 50.0]])
    table = AgentTable.build("v", time, time * 12, track, xy, None, "px", 12, "trajnet")
    linked = realism.link_segments(table, max_jump_px=0.5)
    by_time = {
        (int(t), tuple(p)): int(k)
        for t, p, k in zip(linked.time, linked.xy, linked.track, strict=True)
    }
    assert by_time[(0, (0.0, 0.0))] == by_time[(5, (5.0, 0.0))]
    assert by_time[(3, (50.0, 50.0))] != by_time[(0, (0.0, 0.0))]


def test_label_costs_equal_the_weak_cost_they_replace():
    labels = np.full((200, 200), SDD_WALKWAY, dtype=np.uint8)
    labels[50:150, 60:140] = SDD_GRASS
    labels[:, 180:] = SDD_ROAD
    scene = _scene(labels)
    weak = build_grid(scene, 7.5, 5, 3.0, 2.5)
    by_label = build_grid(scene, 7.5, 5, 1.0, 2.5, ((SDD_GRASS, 3.0),))
    assert np.allclose(weak.cost, by_label.cost)
    road = build_grid(scene, 7.5, 5, 3.0, 2.5, ((SDD_ROAD, 2.0),))
    reach = np.isfinite(road.cost)
    assert np.allclose(road.cost[:, 37:][reach[:, 37:]], 2.0)  # road cells (x >= 185)
    with pytest.raises(ValueError, match="label_costs"):
        RouteConfig(label_costs=((SDD_ROAD, 0.5),))


def test_enter_brings_agents_in_where_and_when_given():
    labels = np.full((200, 400), FLOOR, dtype=np.uint8)
    scene = _scene(labels, FLOOR_WALL_LABELS)
    sim = CrowdSimulator(scene, CrowdConfig(n_agents=2, max_steps=100))
    start = torch.tensor([[20.0, 100.0], [380.0, 50.0]])
    goal = torch.tensor([[380.0, 100.0], [20.0, 50.0]])
    state = sim.reset(seed=0, positions_px=start, goals_px=goal)
    sim.state = state.replace(alive=torch.tensor([[True, False]]))
    for _ in range(3):
        sim.step()
    assert sim.state.alive.tolist() == [[True, False]]
    entering = torch.tensor([[False, True]])
    here = torch.tensor([[[0.0, 0.0], [300.0, 60.0]]])
    velocity = torch.tensor([[[0.0, 0.0], [-30.0, 0.0]]])
    sim.enter(entering, here, velocity, torch.tensor([[0.0, 10.0]]))
    assert sim.state.alive.tolist() == [[True, True]]
    assert sim.state.position[0, 1].tolist() == [300.0, 60.0]
    assert float(sim.state.time_left[0, 1]) == 10.0
    assert float(sim.state.position[0, 0, 0]) > 20.0  # the other agent kept its state
    sim.step()
    assert float(sim.state.position[0, 1, 0]) < 300.0  # walks on towards its goal
    with pytest.raises(ConfigError, match="not alive"):
        sim.enter(entering, here, velocity, torch.tensor([[0.0, 10.0]]))


def test_nsp_enter_keeps_the_others_state(data_root):
    from nsp_env.crowd_models import make_crowd_model
    from nsp_env.scenes import load_scene

    scene = load_scene("sdd/little_0", root=data_root)
    config = CrowdConfig(n_agents=3, max_steps=100)
    model, force = make_crowd_model("nsp", scene, config)
    sim = CrowdSimulator(scene, config, crowd_model=model, force_config=force)
    sim.reset(seed=0)
    sim.state = sim.state.replace(alive=torch.tensor([[True, True, False]]))
    sim.step()
    before = [s.clone() for s in model.encoder_state]
    sim.enter(
        torch.tensor([[False, False, True]]),
        sim.state.position,
        sim.state.velocity,
        sim.state.time_left,
    )
    after = model.encoder_state
    for b, a in zip(before, after, strict=True):
        assert torch.equal(b[:, :2], a[:, :2]) and not torch.equal(b[:, 2], a[:, 2])
    sim.step()  # and the model runs on
    assert torch.isfinite(sim.state.position).all()


def test_replay_scores_zero_on_every_statistic(data_root):
    """The data against itself, through the whole pipeline (entries, simulator, scoring)."""
    scene = "sdd/little_0"
    cells = [
        realism.realism_cell(
            {"scene": scene, "model": m, "seed": 0, "steps": 25, "data_root": str(data_root)}
        )
        for m in ("data", "replay")
    ]
    crowd = realism.cached_crowd(scene, 25, str(data_root))
    assert (crowd.entry > 0).any()  # some pedestrians enter during the window
    row = {r["model"]: r for r in realism.summarise(cells)}["replay"]
    for key in (
        "speed_w1_mps",
        "nn_w1_m",
        "collision_gap_pp",
        "collision_half_r_gap_pp",
        "terrain_gap_pp",
        "walkable_gap_pp",
        "path_ratio_w1",
        "stuck_gap_pp",
    ):
        assert row[key] == pytest.approx(0.0, abs=1e-3), key


def test_a_model_scores_against_the_data(data_root):
    cells = [
        realism.realism_cell(
            {
                "scene": "sdd/little_0",
                "model": m,
                "seed": 0,
                "steps": 13,
                "data_root": str(data_root),
            }
        )
        for m in ("data", "cv")
    ]
    rows = realism.summarise(cells)
    cv = {r["model"]: r for r in rows}["cv"]
    assert cv["speed_w1_mps"] > 0 and cv["agents"] == cells[0]["agents"]
    assert realism.format_table(rows).count("\n") == 3
    assert realism.realism_csv(rows).splitlines()[0].startswith("group,model")


def test_parse_model():
    assert realism.parse_model("nsp+routes") == ("nsp", "geodesic")
    assert realism.parse_model("orca") == ("orca", "straight")
    with pytest.raises(ValueError, match=r"\+routes"):
        realism.parse_model("nsp+fast")
    assert dataclasses.is_dataclass(realism.RealCrowd)
