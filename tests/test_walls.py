"""Solid obstacles: the wall constraint pushes discs out of obstacle pixels (physics/walls.py)."""

from __future__ import annotations

import importlib.util

import cv2
import numpy as np
import pytest
import torch

from nsp_env.physics.walls import WallConstraint

R = 7.5  # disc radius, px
H, W = 200, 300


_EDGE_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def _edge_pixels(obstacle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Obstacle pixels with a free 4-neighbour (the nearest obstacle pixel to any free point
    is one of them)."""
    key = (obstacle.shape, hash(obstacle.tobytes()))
    if key not in _EDGE_CACHE:
        pad = np.pad(obstacle, 1, constant_values=True)
        interior = pad[:-2, 1:-1] & pad[2:, 1:-1] & pad[1:-1, :-2] & pad[1:-1, 2:]
        _EDGE_CACHE[key] = np.nonzero(obstacle & ~interior)
    return _EDGE_CACHE[key]


def true_distance(obstacle: np.ndarray, p) -> float:
    """Euclidean distance from point p = (x, y) to the union of obstacle pixel squares
    (0 when p lies on an obstacle pixel)."""
    col, row = int(np.floor(p[0])), int(np.floor(p[1]))
    if 0 <= row < obstacle.shape[0] and 0 <= col < obstacle.shape[1] and obstacle[row, col]:
        return 0.0
    rows, cols = _edge_pixels(obstacle)
    zero = np.zeros(cols.shape, dtype=float)
    dx = np.maximum.reduce([cols - p[0], zero, p[0] - (cols + 1)])
    dy = np.maximum.reduce([rows - p[1], zero, p[1] - (rows + 1)])
    return float(np.hypot(dx, dy).min())


def wall_map(kind: str) -> np.ndarray:
    obs = np.zeros((H, W), dtype=bool)
    if kind == "east":  # x >= 150 is wall
        obs[:, 150:] = True
    elif kind == "west":  # x < 150
        obs[:, :150] = True
    elif kind == "south":  # y >= 100 (rows grow downwards)
        obs[100:, :] = True
    elif kind == "north":  # y < 100
        obs[:100, :] = True
    elif kind == "pillar":
        m = obs.view(np.uint8)
        cv2.circle(m, (150, 100), 20, 1, -1)
    elif kind == "diagonal":
        yy, xx = np.mgrid[:H, :W]
        obs[:] = xx + 0.6 * yy > 200
    elif kind == "corner":  # concave: walls east and south
        obs[:, 200:] = True
        obs[150:, :] = True
    else:
        raise ValueError(kind)
    return obs


# (map, points into the wall, inward unit normal)
FLAT = {
    "east": ((140.0, 154.0), (30.0, 170.0), (1.0, 0.0)),
    "west": ((146.0, 160.0), (30.0, 170.0), (-1.0, 0.0)),
    "south": ((30.0, 270.0), (90.0, 104.0), (0.0, 1.0)),
    "north": ((30.0, 270.0), (96.0, 110.0), (0.0, -1.0)),
}


def _project(wall, pos, vel, passes: int = 1):
    alive = torch.ones(pos.shape[:2], dtype=torch.bool)
    for _ in range(passes):
        pos, vel = wall.project(pos, vel, R, alive)
    return pos, vel


@pytest.mark.parametrize("kind", list(FLAT))
def test_flat_wall_one_pass(kind: str) -> None:
    (x0, x1), (y0, y1), inward = FLAT[kind]
    obs = wall_map(kind)
    wall = WallConstraint(obs)
    g = torch.Generator().manual_seed(0)
    n = 200
    pos = torch.stack(
        [x0 + (x1 - x0) * torch.rand(n, generator=g), y0 + (y1 - y0) * torch.rand(n, generator=g)],
        -1,
    )[None]
    inward_t = torch.tensor(inward)
    tangent = torch.tensor([-inward[1], inward[0]])
    # Each disc walks into the wall at 10 px/s with a tangential 3 px/s.
    vel = (10.0 * inward_t + 3.0 * tangent).expand(1, n, 2).clone()
    before = np.array([true_distance(obs, p) for p in pos[0].numpy()])
    assert (before < R).mean() > 0.5  # most of them penetrate
    new_pos, new_vel = _project(wall, pos, vel)
    for p, d0, v in zip(new_pos[0].numpy(), before, new_vel[0], strict=True):
        d = true_distance(obs, p)
        assert d >= R - 0.5, (p, d)
        if d0 < R - 0.5:  # was penetrating: moved out, inward velocity gone, tangential kept
            torch.testing.assert_close(v @ inward_t, torch.tensor(0.0), atol=1e-5, rtol=0)
            torch.testing.assert_close(v @ tangent, torch.tensor(3.0), atol=1e-5, rtol=0)
    # The discs move only along the normal.
    moved = new_pos - pos
    torch.testing.assert_close(moved @ tangent, torch.zeros(1, n), atol=1e-4, rtol=0)
    assert bool(((moved @ inward_t) <= 1e-6).all())


@pytest.mark.parametrize("kind", ["pillar", "diagonal", "corner"])
def test_curved_and_concave_walls_two_passes(kind: str) -> None:
    # The simulator projects twice per step (simulator.py), which settles curved walls and
    # concave corners.
    obs = wall_map(kind)
    wall = WallConstraint(obs)
    rng = np.random.default_rng(1)
    pts = []
    for _ in range(300):
        if kind == "pillar":
            a, d = rng.uniform(0, 2 * np.pi), rng.uniform(15.0, 28.0)
            pts.append([150 + d * np.cos(a), 100 + d * np.sin(a)])
        elif kind == "diagonal":
            y = rng.uniform(30, 170)
            pts.append([200 - 0.6 * y + rng.uniform(-4, 8), y])
        else:  # the centre still on the free side, both walls overlapped (a step into it)
            pts.append([rng.uniform(186, 199.99), rng.uniform(136, 149.99)])
    pos = torch.tensor([pts], dtype=torch.float32)
    vel = torch.tensor([[10.0, 10.0]]).expand(1, len(pts), 2).clone()
    new_pos, _ = _project(wall, pos, vel, passes=2)
    worst = min(true_distance(obs, p) for p in new_pos[0].numpy())
    assert worst >= R - 0.5
    # Nobody ends with the centre on an obstacle pixel.
    col = new_pos[0, :, 0].floor().long()
    row = new_pos[0, :, 1].floor().long()
    assert not obs[row.numpy(), col.numpy()].any()


def test_outward_velocity_is_kept() -> None:
    wall = WallConstraint(wall_map("east"))
    pos = torch.tensor([[[147.0, 100.3]]])
    vel = torch.tensor([[[-4.0, 2.0]]])  # already moving away from the wall
    new_pos, new_vel = _project(wall, pos, vel)
    assert float(new_pos[0, 0, 0]) < 147.0  # pushed out
    torch.testing.assert_close(new_vel, vel)


def test_no_effect_far_from_obstacles() -> None:
    obs = wall_map("pillar")
    wall = WallConstraint(obs)
    g = torch.Generator().manual_seed(2)
    pos = torch.rand(2, 400, 2, generator=g) * torch.tensor([W, H])

    def clear(p) -> bool:  # away from the pillar and from the map's edge (also a wall)
        edge = min(p[0], p[1], W - p[0], H - p[1])
        return true_distance(obs, p) > R + 1.0 and edge > R + 1.0

    keep = torch.tensor([[clear(p) for p in env.numpy()] for env in pos])
    pos = pos[:, keep.all(0)]  # same agents in both envs
    vel = torch.randn(pos.shape, generator=g) * 20
    new_pos, new_vel = _project(wall, pos, vel, passes=2)
    assert torch.equal(new_pos, pos) and torch.equal(new_vel, vel)


def test_free_map_outside_map_and_dead_agents_untouched() -> None:
    free = WallConstraint(np.zeros((H, W), bool))
    pos = torch.tensor([[[10.0, 10.0], [0.0, 0.0]]])
    vel = torch.tensor([[[1.0, 2.0], [-3.0, -4.0]]])
    out = free.project(pos, vel, R, torch.ones(1, 2, dtype=torch.bool))
    # Clear of the edge: untouched. In the corner: the map's edge is a wall, pushed inward
    # (diagonally) and the velocity into the corner dropped.
    assert torch.equal(out[0][0, 0], pos[0, 0]) and torch.equal(out[1][0, 0], vel[0, 0])
    assert bool((out[0][0, 1] > 0).all()) and float(out[1][0, 1].abs().max()) < 1.0

    wall = WallConstraint(wall_map("east"))
    pos = torch.tensor([[[155.0, 50.0], [155.0, 60.0], [400.0, 50.0], [-5.0, -5.0]]])
    vel = torch.tensor([[[5.0, 0.0], [5.0, 0.0], [5.0, 0.0], [5.0, 0.0]]])
    alive = torch.tensor([[True, False, True, True]])
    new_pos, new_vel = wall.project(pos, vel, R, alive)
    assert float(new_pos[0, 0, 0]) <= 150.0 - R + 0.5  # alive and inside: pushed out
    assert torch.equal(new_pos[0, 1:], pos[0, 1:]) and torch.equal(new_vel[0, 1:], vel[0, 1:])


def test_signed_distance_is_zero_on_pixel_edges() -> None:
    wall = WallConstraint(wall_map("east"))  # boundary at x = 150
    xs = torch.tensor([140.0, 145.25, 149.5, 150.0, 150.5, 152.0, 157.75])
    pos = torch.stack([xs, torch.full_like(xs, 100.0)], -1)
    sdf, normal, inside = wall.lookup(pos)
    torch.testing.assert_close(sdf, 150.0 - xs, atol=1e-4, rtol=0)
    torch.testing.assert_close(normal, torch.tensor([[-1.0, 0.0]]).expand(7, 2), atol=1e-4, rtol=0)
    assert bool(inside.all())
    _, _, inside = wall.lookup(torch.tensor([[-0.1, 5.0], [300.0, 5.0], [5.0, 200.0]]))
    assert not bool(inside.any())


def test_exact_contact_is_stable() -> None:
    # A disc touching the wall (distance exactly r) is not moved; its velocity is not changed.
    wall = WallConstraint(wall_map("south"))
    pos = torch.tensor([[[80.3, 100.0 - R]]])
    vel = torch.tensor([[[2.0, 5.0]]])
    new_pos, new_vel = _project(wall, pos, vel)
    torch.testing.assert_close(new_pos, pos, atol=1e-4, rtol=0)
    torch.testing.assert_close(new_vel, vel, atol=1e-4, rtol=0)


def test_per_agent_radius() -> None:
    # Each disc keeps its own radius from the wall; [N], [B, N] and 0-d tensors all broadcast.
    wall = WallConstraint(wall_map("east"))  # boundary at x = 150
    radii = torch.tensor([4.0, 7.5, 15.0])
    pos = torch.tensor([[[148.0, 50.0], [148.0, 100.0], [148.0, 150.0]]]).expand(2, 3, 2)
    vel = torch.tensor([5.0, 1.0]).expand(2, 3, 2)
    alive = torch.ones(2, 3, dtype=torch.bool)
    for radius in (radii, radii.expand(2, 3)):
        new_pos, new_vel = wall.project(pos, vel, radius, alive)
        expected = (150.0 - radius).expand(2, 3)
        torch.testing.assert_close(new_pos[..., 0], expected, atol=1e-3, rtol=0)
        slid = torch.tensor([0.0, 1.0]).expand(2, 3, 2)  # inward part dropped
        torch.testing.assert_close(new_vel, slid, atol=1e-5, rtol=0)
    # Per environment: env 1's discs are larger; a disc already clear of its radius stays put.
    per_env = torch.tensor([[1.0, 1.0, 1.0], [10.0, 10.0, 10.0]])
    clear = torch.tensor([[[145.0, 100.0]]]).expand(2, 1, 2)
    new_pos, _ = wall.project(clear, vel[:, :1], per_env[:, :1], alive[:, :1])
    assert torch.equal(new_pos[0], clear[0])
    torch.testing.assert_close(new_pos[1, 0, 0], torch.tensor(140.0), atol=1e-3, rtol=0)
    # A 0-d tensor is the scalar.
    a = wall.project(pos, vel, torch.tensor(R), alive)
    b = wall.project(pos, vel, R, alive)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])


def test_map_border_is_solid_with_solid_walls() -> None:
    """A crowd walking off the map's edge stops at it (disc inside), velocity along it dropped."""
    from nsp_env.env import CrowdConfig, CrowdSimulator
    from nsp_env.scenes import load_scene

    scene = load_scene("plaza")
    sim = CrowdSimulator(scene, CrowdConfig(n_agents=3, max_steps=100, on_goal="respawn"))
    h, w = scene.labels.shape
    start = torch.tensor([[[20.0, 500.0], [w - 20.0, 500.0], [750.0, 20.0]]])
    goal = torch.tensor([[[-400.0, 500.0], [w + 400.0, 500.0], [750.0, -400.0]]])  # off the map
    sim.reset(seed=0, positions_px=start, goals_px=goal)
    r = sim.radius_px
    for _ in range(20):
        sim.step()
        p = sim.state.position[0]
        # Open floor along the edge: the whole disc stays on the map.
        assert bool((p[:, 0] >= r - 0.5).all() and (p[:, 0] <= w - r + 0.5).all())
        assert bool((p[:, 1] >= r - 0.5).all() and (p[:, 1] <= h - r + 0.5).all())
    # Pressed against the border, the outward speed is gone.
    v = sim.state.velocity[0]
    assert float(v[0, 0]) == 0.0 and float(v[1, 0]) == 0.0 and float(v[2, 1]) == 0.0


@pytest.mark.skipif(
    importlib.util.find_spec("numba") is None, reason="numba not installed (the torch path runs)"
)
@pytest.mark.parametrize("kind", ["pillar", "diagonal", "corner"])
@pytest.mark.parametrize("per_agent", [False, True])
def test_numba_projection_matches_the_torch_reference(kind: str, per_agent: bool) -> None:
    # The compiled pass repeats the reference's float32 arithmetic: equal to its rounding
    # (bit for bit on the hosts measured; 1e-4 px and px/s allowed, a few float32 ulps at 300 px).
    wall = WallConstraint(wall_map(kind))
    g = torch.Generator().manual_seed(3)
    pos = torch.rand(2, 3000, 2, generator=g) * torch.tensor([W + 20.0, H + 20.0]) - 10.0
    vel = 40 * torch.randn(2, 3000, 2, generator=g)
    alive = torch.rand(2, 3000, generator=g) > 0.1
    radius = 4 + 6 * torch.rand(2, 3000, generator=g) if per_agent else R
    out = {}
    for backend in ("torch", "numba"):
        wall.backend = backend
        out[backend] = wall.project(pos, vel, radius, alive, passes=2)
    (p_ref, v_ref), (p_nb, v_nb) = out["torch"], out["numba"]
    assert not torch.equal(p_ref, pos)  # discs were pushed out: the comparison has work
    torch.testing.assert_close(p_nb, p_ref, rtol=0, atol=1e-4)
    torch.testing.assert_close(v_nb, v_ref, rtol=0, atol=1e-4)
    assert torch.equal(p_nb[~alive], pos[~alive])  # dead slots untouched


def test_wall_backend_is_checked() -> None:
    with pytest.raises(ValueError, match="backend"):
        WallConstraint(wall_map("pillar"), backend="cuda")
    wall = WallConstraint(wall_map("pillar"), backend="torch")
    assert not wall._use_numba(torch.zeros(1, 1, 2), torch.zeros(1, 1, 2))
