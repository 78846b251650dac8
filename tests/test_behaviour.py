"""Crowd behaviour through `CrowdSimulator`: arrival on time, head-on passing, solid walls."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nsp_env.env import CrowdConfig, CrowdSimulator
from nsp_env.physics import FixedParameters
from nsp_env.physics.walls import WallConstraint
from nsp_env.scenes import load_scene
from nsp_env.scenes.builtin import FLOOR, FLOOR_WALL_LABELS
from nsp_env.scenes.scene import Scene


def free_scene() -> Scene:
    labels = np.full((300, 500), FLOOR, dtype=np.uint8)
    everywhere = np.ones(labels.shape, dtype=bool)
    return Scene(
        name="free",
        labels=labels,
        label_specs=FLOOR_WALL_LABELS,
        metres_per_pixel=0.04,
        spawn_mask=everywhere,
        goal_mask=everywhere,
        agent_radius_px=7.5,
    )


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_lone_agent_arrives_at_its_deadline(seed: int) -> None:
    sim = CrowdSimulator(free_scene(), CrowdConfig(n_agents=1, max_steps=100))
    state = sim.reset(seed=seed, positions_px=[[50.0, 150.0]], goals_px=[[420.0, 120.0]])
    deadline_steps = float(state.time_left[0, 0]) / sim.config.dt
    assert 15 < deadline_steps < 60
    arrived_at = None
    for k in range(1, 100):
        out = sim.step()
        assert float(out.forces.pedestrian.abs().max()) == 0.0  # alone
        assert float(out.forces.environment.abs().max()) == 0.0  # free map
        if bool(out.arrived[0, 0]):
            arrived_at = k
            break
    assert arrived_at is not None
    # Within the goal radius (15 px at 0.6 m) by the deadline, and not much before it.
    assert deadline_steps - 2 <= arrived_at <= math.ceil(deadline_steps) + 1
    assert bool(out.terminated[0, 0]) and not bool(sim.state.alive[0, 0])


def test_lone_agent_without_goal_radius_lands_on_goal_at_deadline() -> None:
    # Tiny goal radius: the agent walks until the deadline step, where v_des aims at the goal
    # within one step; it ends (nearly) on the goal.
    cfg = CrowdConfig(n_agents=1, max_steps=100, goal_radius_m=1e-3, max_desired_speed_mps=None)
    sim = CrowdSimulator(free_scene(), cfg)
    state = sim.reset(seed=5, positions_px=[[60.0, 60.0]], goals_px=[[400.0, 250.0]])
    steps = math.ceil(float(state.time_left[0, 0]) / cfg.dt)
    dist = []
    for _ in range(steps + 3):
        sim.step()
        dist.append(float((sim.state.position - sim.state.goal).norm()))
    assert min(dist[steps - 2 : steps + 3]) < 3.0  # px
    assert min(dist[: max(steps - 4, 1)]) > 3.0  # not there long before


@pytest.mark.parametrize("lateral_px", [3.0, 4.0, 5.0])
@pytest.mark.parametrize("row", [120.0, 150.0, 190.0])
def test_head_on_pair_passes_without_overlap(lateral_px: float, row: float) -> None:
    # Two pedestrians walk at each other along the corridor, offset by a few px. k_nj = 100
    # px/s^2 is the top of the NSP Collision-Network's range (100 sigmoid); with the weak
    # hand-tuned sf25 (k = 25) such a near-symmetric head-on meeting ends in contact.
    scene = load_scene("corridor")
    sim = CrowdSimulator(
        scene, CrowdConfig(n_agents=2, max_steps=150), crowd_model=FixedParameters(0.5, 100.0, 65.0)
    )
    start = [[200.0, row], [1300.0, row + lateral_px]]
    goal = [[1300.0, row], [200.0, row + lateral_px]]
    sim.reset(seed=0, positions_px=start, goals_px=goal)
    two_r = 2 * sim.radius_px
    closest, met = math.inf, False
    arrived = torch.zeros(2, dtype=torch.bool)
    for _ in range(150):
        out = sim.step()
        arrived |= out.arrived[0]
        assert out.contacts.shape[0] == 0
        if not bool(sim.state.alive.all()):
            break
        p = sim.state.position[0]
        closest = min(closest, float((p[0] - p[1]).norm()))
        met |= bool(out.forces.pedestrian.abs().max() > 0)
    while bool(sim.state.alive.any()) and sim.step_count < 150:
        arrived |= sim.step().arrived[0]
    assert met  # they did interact
    assert closest > two_r
    assert int(sim.ledger.pair_counts[0]) == 0
    assert bool(arrived.all())  # both reached the far end: they passed each other


@pytest.mark.parametrize("walls", ["solid", "none"])
def test_crowd_stays_out_of_obstacles(walls: str) -> None:
    scene = load_scene("corridor")
    cfg = CrowdConfig(n_agents=30, max_steps=200, on_goal="respawn", walls=walls)
    sim = CrowdSimulator(scene, cfg, n_envs=2)
    sim.reset(seed=1)
    obstacle = torch.from_numpy(np.ascontiguousarray(scene.obstacle_mask))
    sdf = WallConstraint(scene.obstacle_mask)
    on_obstacle = total = 0
    clearance = math.inf
    for _ in range(200):
        sim.step()
        p, alive = sim.state.position, sim.state.alive
        assert torch.isfinite(p).all()
        col = p[..., 0].floor().long().clamp(0, scene.width - 1)
        row = p[..., 1].floor().long().clamp(0, scene.height - 1)
        on_obstacle += int((obstacle[row, col] & alive).sum())
        total += int(alive.sum())
        clearance = min(clearance, float(sdf.lookup(p)[0][alive].min()))
    assert total == 200 * 2 * 30  # respawn: everyone walks all the time
    if walls == "solid":
        assert on_obstacle == 0
        assert clearance >= sim.radius_px - 0.5  # discs, not just centres, stay out
    else:
        # Pure NSP: the soft F_env alone lets pedestrians into walls and pillars (which is
        # why the env makes obstacles solid by default).
        assert on_obstacle > 0


def test_rays_read_the_distance_to_the_first_obstacle() -> None:
    """Each ray reports its first blocked sample (obstacle pixel or off the map), else its range."""
    from nsp_env.env.observation import RayCaster

    mask = torch.zeros(200, 300, dtype=torch.bool)
    mask[:, 150:] = True  # a wall from x = 150 px on
    rays = RayCaster(mask, n_rays=4, range_px=100.0, n_samples=32)  # +x, +y, -x, -y
    distance = rays.cast(torch.tensor([[[100.0, 100.5], [100.0, 10.0]]]))[0]
    step = 100.0 / 32
    # Agent 0: the wall 50 px ahead along +x (a sample lands on x = 150); open floor elsewhere.
    assert float(distance[0, 0]) == pytest.approx(50.0, abs=step)
    assert distance[0, 1:].tolist() == [100.0, 100.0, 100.0]
    # Agent 1: 10 px below the map's top edge; looking up (-y) it leaves the map after 10 px.
    assert float(distance[1, 3]) == pytest.approx(10.0 + step, abs=step)
    assert float(distance[1, 0]) == pytest.approx(50.0, abs=step)
