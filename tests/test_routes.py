"""Geodesic routes, reachable starts and goals, stuck pedestrians (nsp_env.routes)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from nsp_env.env import CrowdConfig, CrowdSimulator
from nsp_env.env.simulator import RouteWarning
from nsp_env.routes import RouteConfig, RoutePlanner, StuckConfig, StuckDetector
from nsp_env.scenes.builtin import FLOOR, FLOOR_WALL_LABELS, WALL
from nsp_env.scenes.scene import Scene
from nsp_env.scenes.sdd import SDD_GRASS, SDD_LABELS, SDD_WALKWAY

MPP = 0.04
GEODESIC = RouteConfig(mode="geodesic")


def _scene(labels: np.ndarray, specs=FLOOR_WALL_LABELS, name: str = "test/routes") -> Scene:
    everywhere = np.ones(labels.shape, dtype=bool)
    return Scene(name, labels, specs, MPP, everywhere, everywhere, agent_radius_px=7.5)


def _wall_with_gap() -> Scene:
    """400 x 400 px room, a wall at x = 200-230 from the top down to y = 300 (gap below)."""
    labels = np.full((400, 400), FLOOR, dtype=np.uint8)
    labels[:300, 200:230] = WALL
    return _scene(labels)


def test_geodesic_distance_goes_round_the_wall():
    scene = _wall_with_gap()
    planner = RoutePlanner(scene, 7.5, RouteConfig(cell_m=0.2))  # 5 px cells
    start, goal = torch.tensor([[100.0, 100.0]]), torch.tensor([[300.0, 100.0]])
    slot = planner.assign(goal)
    # Shortest path: down round the wall's end inflated by the radius, two corners at
    # (192.5, 307.5) and (237.5, 307.5): taut string 2 * hypot(92.5, 207.5) + 45.
    taut = 2 * math.hypot(92.5, 207.5) + 45.0
    got = float(planner.remaining_px(start, slot))
    assert taut * 0.97 < got < taut * 1.10  # 8-connected Dijkstra overestimates by <= 8 %
    assert float(torch.linalg.vector_norm(goal - start)) == pytest.approx(200.0)


def test_subgoal_lies_on_the_route_at_the_lookahead():
    scene = _wall_with_gap()
    planner = RoutePlanner(scene, 7.5, RouteConfig(cell_m=0.2))
    start, goal = torch.tensor([[100.0, 100.0]]), torch.tensor([[300.0, 100.0]])
    slot = planner.assign(goal)
    sub, path, direct = planner.subgoals(start, goal, slot, torch.tensor([120.0]))
    assert not bool(direct)
    assert 120.0 <= float(path) <= 120.0 + 5 * math.sqrt(2)  # one hop of overshoot at most
    # The route heads down towards the gap, not through the wall to the right.
    assert float(sub[0, 1]) > 150.0
    assert float(sub[0, 0]) < 200.0
    assert bool(planner._in_sight(start, sub, 64))
    # Within the look-ahead of the goal the sub-goal is the goal itself.
    near = torch.tensor([[290.0, 120.0]])
    sub, _, direct = planner.subgoals(near, goal, slot, torch.tensor([120.0]))
    assert bool(direct) and torch.equal(sub, goal)


def test_a_goal_in_plain_sight_is_walked_at_straight():
    labels = np.full((300, 600), FLOOR, dtype=np.uint8)
    planner = RoutePlanner(_scene(labels), 7.5, RouteConfig(cell_m=0.2))
    start, goal = torch.tensor([[50.0, 150.0]]), torch.tensor([[550.0, 153.0]])
    sub, path, direct = planner.subgoals(start, goal, planner.assign(goal), torch.tensor([200.0]))
    assert bool(direct) and torch.equal(sub, goal)  # no grid quantisation of the heading


def test_lawn_is_dearer_than_the_walkway():
    """A lawn square between start and goal, walkway round it: the route skirts the lawn when
    the detour is cheaper than twice the lawn's length."""
    labels = np.full((400, 400), SDD_WALKWAY, dtype=np.uint8)
    labels[120:280, 100:300] = SDD_GRASS
    scene = _scene(labels, SDD_LABELS)
    start, goal = torch.tensor([[50.0, 200.0]]), torch.tensor([[350.0, 200.0]])
    dear = RoutePlanner(scene, 7.5, RouteConfig(weak_cost=3.0))
    cheap = RoutePlanner(scene, 7.5, RouteConfig(weak_cost=1.0))
    assert float(cheap.remaining_px(start, cheap.assign(goal))) == pytest.approx(300, rel=0.03)
    detour = float(dear.remaining_px(start, dear.assign(goal)))
    assert 300 * 1.05 < detour < 300 * 2.0
    sub, _, _ = dear.subgoals(start, goal, dear.assign(goal), torch.tensor([150.0]))
    assert not (120 <= float(sub[0, 1]) < 280 and 100 <= float(sub[0, 0]) < 300)


def test_fields_are_shared_per_goal_region_and_evicted_least_recently_used():
    labels = np.full((300, 300), FLOOR, dtype=np.uint8)
    planner = RoutePlanner(_scene(labels), 7.5, RouteConfig(goal_region_m=1.0, max_fields=2))
    goals = torch.tensor([[100.0, 100.0], [110.0, 105.0], [200.0, 200.0]])  # 25 px regions
    slots = planner.assign(goals)
    assert slots[0] == slots[1] != slots[2]
    assert planner.fields_built == 2
    planner.assign(torch.tensor([[50.0, 250.0]]), keep=slots[2:])
    assert planner.fields_built == 3
    assert planner.assign(goals[2:]) == slots[2]  # kept, not rebuilt
    assert planner.fields_built == 3


def test_snap_moves_goals_out_of_walls_and_off_the_border():
    scene = _wall_with_gap()
    planner = RoutePlanner(scene, 7.5, RouteConfig(goal_margin_m=0.1))  # keep 7.5 + 2.5 px
    bad = torch.tensor([[205.0, 50.0], [1.0, 1.0], [399.0, 200.0]])  # wall, corner, border
    assert not bool(planner.is_reachable(bad).any())
    snapped = planner.snap(bad)
    assert bool(planner.is_reachable(snapped).all())
    clear = torch.tensor([[205.0 - 15.0, 50.0], [11.0, 11.0], [389.0, 200.0]])
    assert torch.allclose(snapped, clear, atol=6.0)
    good = torch.tensor([[100.0, 100.0]])
    assert torch.equal(planner.snap(good), good)


def test_sealed_pocket_is_not_reachable():
    labels = np.full((300, 300), FLOOR, dtype=np.uint8)
    labels[100:200, 100:200] = WALL
    labels[120:180, 120:180] = FLOOR  # a courtyard with no door
    planner = RoutePlanner(_scene(labels), 7.5)
    assert not bool(planner.is_reachable(torch.tensor([150.0, 150.0])))
    assert bool(planner.is_reachable(torch.tensor([50.0, 50.0])))


def test_user_goal_inside_a_wall_warns_and_is_moved():
    sim = CrowdSimulator(_wall_with_gap(), CrowdConfig(n_agents=2, routes=GEODESIC))
    goals = torch.tensor([[215.0, 100.0], [300.0, 100.0]])
    with pytest.warns(RouteWarning, match="1 of the given goals_px"):
        state = sim.reset(seed=0, goals_px=goals)
    assert bool(sim.routes.is_reachable(state.goal).all())
    assert torch.equal(state.goal[0, 1], goals[1])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        CrowdSimulator(
            _wall_with_gap(), CrowdConfig(n_agents=2, routes=RouteConfig(mode="straight"))
        ).reset(seed=0, goals_px=goals)  # the paper's protocol takes goals as given


def _walk(scene: Scene, mode: str, steps: int) -> tuple[int, CrowdSimulator]:
    config = CrowdConfig(
        n_agents=1, routes=RouteConfig(mode=mode), stuck=StuckConfig(replan="none")
    )
    sim = CrowdSimulator(scene, config)
    sim.reset(seed=0, positions_px=[[100.0, 100.0]], goals_px=[[300.0, 100.0]])
    for k in range(steps):
        if bool(sim.step().arrived.any()):
            return k + 1, sim
    return -1, sim


def test_a_pedestrian_behind_a_wall_arrives_with_routes_and_is_stuck_without():
    """Behaviour: the straight-line goal pins the pedestrian to the wall (counted stuck); the
    route leads it round through the gap."""
    scene = _wall_with_gap()
    arrived_at, sim = _walk(scene, "geodesic", 60)
    assert arrived_at > 0
    assert int(sim.stuck_total.sum()) == 0
    arrived_at, sim = _walk(scene, "straight", 60)
    assert arrived_at == -1
    # Pinned from about step 10 on, not replanned: one onset, however long it stays stuck.
    assert int(sim.stuck_total.sum()) == 1
    assert bool(sim.stuck_detector.update(sim.state.position, sim.state.alive).all())


def test_stuck_detector_flags_exactly_after_the_window():
    det = StuckDetector(window_steps=5, min_displacement_px=10.0)
    still = torch.zeros(1, 2, 2)
    det.reset(still)
    alive = torch.ones(1, 2, dtype=torch.bool)
    flags = []
    for k in range(1, 8):
        position = torch.tensor([[[0.0, 0.0], [3.0 * k, 0.0]]])  # agent 1 walks 3 px a step
        flags.append(det.update(position, alive)[0].tolist())
    assert [f[0] for f in flags] == [False] * 4 + [True] * 3  # still for a whole window
    assert not any(f[1] for f in flags)  # 15 px per window >= 10 px
    det.restart(torch.tensor([[True, False]]), position)
    assert not bool(det.update(position, alive)[0, 0])
    dead = torch.zeros(1, 2, dtype=torch.bool)
    assert not bool(det.update(position, dead).any())


def test_stuck_pedestrians_get_a_new_reachable_goal():
    scene = _wall_with_gap()
    config = CrowdConfig(
        n_agents=1,
        routes=RouteConfig(mode="straight"),
        stuck=StuckConfig(window_s=4.0, replan="goal"),
    )
    sim = CrowdSimulator(scene, config)
    sim.reset(seed=0, positions_px=[[100.0, 100.0]], goals_px=[[300.0, 100.0]])
    replanned = False
    for _ in range(60):
        out = sim.step()
        if bool(out.stuck.any()):
            replanned = not torch.equal(sim.state.goal[0, 0], torch.tensor([300.0, 100.0]))
            break
    assert replanned


def test_routes_are_deterministic():
    from nsp_env.scenes import load_scene

    def run() -> torch.Tensor:
        config = CrowdConfig(n_agents=20, max_steps=20, routes=GEODESIC)
        sim = CrowdSimulator(load_scene("plaza"), config)
        sim.reset(seed=3)
        for _ in range(20):
            sim.step()
        return sim.state.position.clone()

    assert torch.equal(run(), run())


def test_straight_mode_samples_as_before():
    """RouteConfig(mode="straight"), the default, keeps the paper's sampling: no planner."""
    assert CrowdConfig().routes.mode == "straight"
    from nsp_env.scenes import load_scene

    sim = CrowdSimulator(
        load_scene("plaza"), CrowdConfig(n_agents=5, routes=RouteConfig(mode="straight"))
    )
    assert sim.routes is None and sim.spawner.sight and sim.spawner.anywhere_cells is None


@pytest.mark.parametrize("name", ["sdd/deathCircle_0", "sdd/hyang_3", "sdd/bookstore_5"])
def test_small_border_band_still_holds_a_hundred(data_root, name):
    """bookstore_5: the border band fails even the area bound (`check_capacity`); the crowd
    starts anywhere reachable instead of raising SpawnError."""
    from nsp_env.scenes import load_scene

    scene = load_scene(name, root=data_root)
    sim = CrowdSimulator(scene, CrowdConfig(n_agents=100, routes=GEODESIC))
    state = sim.reset(seed=0)
    assert bool(sim.routes.is_reachable(state.position).all())
    assert bool(sim.routes.is_reachable(state.goal).all())
    d = torch.cdist(state.position[0], state.position[0]) + 1e9 * torch.eye(100)
    assert float(d.min()) >= 2 * sim.radius_px - 1e-3


def test_every_reachable_start_gets_a_sub_goal_ahead():
    """No route stalls: wherever a pedestrian stands in the reachable part of plaza, its
    sub-goal towards a far goal is at least one cell away (or the goal itself)."""
    from nsp_env.scenes import load_scene

    scene = load_scene("plaza")
    planner = RoutePlanner(scene, 7.5)
    g = torch.Generator().manual_seed(0)
    cells = torch.from_numpy(np.flatnonzero(planner.grid.reachable_px))
    pick = cells[torch.randint(len(cells), (2000,), generator=g)]
    start = torch.stack([pick % scene.width, pick // scene.width], -1).float() + 0.5
    goal = planner.snap(torch.tensor([[1450.0, 50.0]])).expand(2000, 2)
    sub, path, direct = planner.subgoals(
        start, goal, planner.assign(goal), torch.full((2000,), 150.0)
    )
    step = torch.linalg.vector_norm(sub - start, dim=-1)
    assert bool((direct | (step >= 0.9 * planner.grid.cell_px)).all())


@pytest.mark.parametrize(
    "make, fragment",
    [
        (lambda: RouteConfig(mode="astar"), "mode must be"),
        (lambda: RouteConfig(weak_cost=0.5), "weak_cost must be at least 1"),
        (lambda: RouteConfig(cell_m=0.0), "cell_m must be a positive"),
        (lambda: StuckConfig(window_s=-1.0), "window_s must be a positive"),
        (lambda: StuckConfig(replan="teleport"), "replan must be"),
    ],
)
def test_bad_route_settings_name_the_setting(make, fragment):
    with pytest.raises(ValueError, match=fragment):
        make()


def test_density_protocol_routes_switch():
    from nsp_env.experiments.density import DensityProtocol, density_cells, summarise

    with pytest.raises(ValueError, match="DensityProtocol.routes"):
        DensityProtocol(routes="curvy")
    cells = density_cells({"plaza": [10]}, ["sf25"], [0], DensityProtocol(routes="geodesic"))
    assert cells[0]["protocol"]["routes"] == "geodesic"
    base = {"scene": "plaza", "agents": 10, "model": "sf25", "mode": "closed", "seed": 0}
    rows = summarise(
        [
            {**base, "routes": "straight", "rates_percent": [1.0], "avg_percent": 1.0},
            {
                **base,
                "routes": "geodesic",
                "rates_percent": [0.0],
                "avg_percent": 0.0,
                "stuck_events": 2,
            },
        ]
    )
    assert [r["routes"] for r in rows] == ["straight", "geodesic"]
    assert rows[1]["mean_stuck_events"] == 2.0


def test_partial_reset_keeps_routes_of_the_other_environments():
    """A vector env's autoreset (`CrowdSimulator.reset_envs`) with routes: the restarted
    environment gets reachable goals with route fields and a fresh stuck window, the others
    keep their routes, and the batch steps on."""
    from nsp_env.scenes import load_scene

    config = CrowdConfig(n_agents=6, on_goal="respawn", routes=RouteConfig(mode="geodesic"))
    sim = CrowdSimulator(load_scene("corridor"), config, n_envs=3)
    sim.reset(seed=1)
    for _ in range(3):
        sim.step()
    slots_before = sim._route_slot.clone()
    mask = torch.tensor([False, True, False])
    after = sim.reset_envs(mask, [torch.Generator().manual_seed(s) for s in (10, 11, 12)])
    assert torch.equal(sim._route_slot[~mask], slots_before[~mask])
    assert torch.equal(sim.routes.snap(after.goal[1]), after.goal[1])  # reachable goals
    remaining = sim.routes.remaining_px(after.position[1], sim._route_slot[1])
    assert torch.isfinite(remaining).all()
    assert int(sim.stuck_total[1]) == 0
    for _ in range(3):
        outcome = sim.step()
    assert outcome.stuck is not None and torch.isfinite(sim.state.position).all()
