"""`ORCAPolicy`: Optimal Reciprocal Collision Avoidance (van den Berg et al., 2011) via ``pyrvo``.

The classic velocity-obstacle baseline. ``pyrvo`` wraps the RVO2 C++ library; install it with
``pip install "nsp-env[orca]"`` (or ``pip install pyrvo``). Each step, for each environment, one
RVO2 simulator gets every live agent's position and velocity, a preferred velocity for the
policy's own agents (the same v_des = (goal - p) / time_left, capped, that the NSP goal force uses)
and the current velocity for everybody else (so RL agents and other policies' agents are avoided
as ordinary, reciprocating neighbours); ORCA's collision-free velocity v_orca becomes the
acceleration (v_orca - v) / dt, which the simulator's semi-implicit Euler step turns back into
v_orca exactly.

Obstacles are the scene's obstacle pixels, traced into polygons once per scene (OpenCV contours,
simplified by ``simplify_px``): solid regions counter-clockwise, free holes inside them clockwise,
as RVO2 expects.

RVO2 is a per-agent library, so setting and reading its state is a Python loop over agents (the
one exception to the "no per-agent loop" rule of `policies.base`); its neighbour search and the
linear programs run in C++. Dead slots are parked far away, one apart from the other, because
RVO2 cannot remove single agents (and its ``clear_agents`` leaves stale pointers in its k-d tree).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from nsp_env.env.simulator import CrowdSimulator
from nsp_env.physics.goal import desired_velocity

INSTALL_HINT = (
    'ORCAPolicy needs the optional "orca" extra: pip install "nsp-env[orca]" '
    "(or: pip install pyrvo), which provides the RVO2 ORCA library's Python bindings"
)


def _import_pyrvo():
    try:
        import pyrvo
    except ImportError as err:
        raise ImportError(f"{INSTALL_HINT} ({err})") from err
    return pyrvo


def obstacle_polygons(mask: np.ndarray, simplify_px: float = 1.5) -> list[np.ndarray]:
    """Polygons ``[V, 2]`` (x, y px) of an ``[H, W]`` obstacle mask, in RVO2 orientation.

    Outer boundaries of obstacle regions are counter-clockwise (solid), boundaries of free holes
    inside them clockwise, both with positive orientation meaning counter-clockwise in the (x, y)
    numbers given to RVO2. Vertices are the centres (index + 0.5) of boundary pixels; slivers
    under one square pixel in area are dropped.
    """
    import cv2

    mask = np.ascontiguousarray(np.asarray(mask, dtype=np.uint8))
    if not mask.any():
        return []
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    polygons = []
    for contour, (_, _, _, parent) in zip(contours, hierarchy[0], strict=True):
        if simplify_px > 0:
            contour = cv2.approxPolyDP(contour, simplify_px, True)
        points = contour[:, 0, :].astype(np.float64) + 0.5  # pixel centres
        if len(points) < 2:
            continue
        x, y = points[:, 0], points[:, 1]
        area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
        solid = parent < 0
        if len(points) > 2 and abs(area) < 1.0:
            continue
        if (area < 0) == solid:  # solid: counter-clockwise (area > 0); hole: clockwise
            points = points[::-1]
        polygons.append(points)
    return polygons


class ORCAPolicy:
    """ORCA agents (RVO2 through ``pyrvo``). Lengths in metres, converted with the scene's scale.

    Args:
        neighbour_distance_m: neighbours farther than this are ignored, m.
        max_neighbours: at most this many neighbours per agent.
        time_horizon_s: ORCA's time horizon for other agents, s.
        time_horizon_obstacles_s: the same for obstacles, s.
        radius_m: agent radius for ORCA; the simulator's contact radius when None.
        max_speed_mps: the largest speed ORCA may choose, m/s; the simulator's cap on |v_des|
            (``CrowdConfig.max_desired_speed_mps``) or 2.5 m/s when None.
        obstacles: add the scene's obstacle polygons.
        simplify_px: polygon simplification tolerance, px.
    """

    def __init__(
        self,
        neighbour_distance_m: float = 5.0,
        max_neighbours: int = 10,
        time_horizon_s: float = 2.0,
        time_horizon_obstacles_s: float = 1.0,
        radius_m: float | None = None,
        max_speed_mps: float | None = None,
        obstacles: bool = True,
        simplify_px: float = 1.5,
    ):
        self._pyrvo = _import_pyrvo()
        self.neighbour_distance_m = neighbour_distance_m
        self.max_neighbours = int(max_neighbours)
        self.time_horizon_s = time_horizon_s
        self.time_horizon_obstacles_s = time_horizon_obstacles_s
        self.radius_m = radius_m
        self.max_speed_mps = max_speed_mps
        self.obstacles = obstacles
        self.simplify_px = simplify_px
        self._polygons: dict[int, tuple[object, list[np.ndarray]]] = {}
        self._sims: list = []
        self._shape: tuple[int, int] | None = None

    def _max_speed_px(self, sim: CrowdSimulator) -> float:
        mps = self.max_speed_mps
        if mps is None:
            mps = sim.config.max_desired_speed_mps or 2.5
        return mps / sim.metres_per_pixel

    def _build(self, sim: CrowdSimulator) -> None:
        mpp = sim.metres_per_pixel
        radius = sim.radius_px if self.radius_m is None else self.radius_m / mpp
        polygons = []
        if self.obstacles:
            cached = self._polygons.get(id(sim.scene))
            if cached is None or cached[0] is not sim.scene:  # keyed by identity, kept alive
                cached = (sim.scene, obstacle_polygons(sim.scene.obstacle_mask, self.simplify_px))
                self._polygons[id(sim.scene)] = cached
            polygons = cached[1]
        self._sims = []
        for _ in range(sim.n_envs):
            rvo = self._pyrvo.RVOSimulator(
                float(sim.config.dt),
                float(self.neighbour_distance_m / mpp),
                self.max_neighbours,
                float(self.time_horizon_s),
                float(self.time_horizon_obstacles_s),
                float(radius),
                float(self._max_speed_px(sim)),
            )
            for polygon in polygons:
                rvo.add_obstacle(polygon.tolist())
            if polygons:
                rvo.process_obstacles()
            for i in range(sim.n_agents):
                rvo.add_agent(self._parking(sim, i))
            if self.radius_m is None and not sim.uniform_radius:
                # Per-agent discs (e.g. a robot among pedestrians): RVO2 keeps one radius each.
                for i, r in enumerate(sim.radii_px[len(self._sims)].tolist()):
                    rvo.set_agent_radius(i, float(r))
            self._sims.append(rvo)
        self._shape = (sim.n_envs, sim.n_agents)

    def _parking(self, sim: CrowdSimulator, slot: int) -> tuple[float, float]:
        """A far-away spot for a dead slot, farther than the neighbour distance from any other."""
        gap = 4.0 * self.neighbour_distance_m / sim.metres_per_pixel
        return (-1.0e5 - gap * slot, -1.0e5)

    def reset(self, sim: CrowdSimulator, agents: Tensor, generator: torch.Generator) -> None:
        if self._shape != (sim.n_envs, sim.n_agents) or not self._sims:
            self._build(sim)

    def act(self, sim: CrowdSimulator, agents: Tensor) -> Tensor:
        if self._shape != (sim.n_envs, sim.n_agents):
            self._build(sim)
        state, dt = sim.state, sim.config.dt
        mine = (agents & state.alive).cpu().numpy()
        alive = state.alive.cpu().numpy()
        v_des = desired_velocity(
            state.position, state.goal, state.time_left, dt, self._max_speed_px(sim)
        )
        position = state.position.detach().cpu().numpy().astype(np.float64)
        velocity = state.velocity.detach().cpu().numpy().astype(np.float64)
        preferred = np.where(mine[..., None], v_des.detach().cpu().numpy(), velocity)
        new_velocity = velocity.copy()
        for b, rvo in enumerate(self._sims):
            # RVO2 keeps per-agent state in C++: a loop over agents is its only interface.
            for i in range(sim.n_agents):
                if alive[b, i]:
                    rvo.set_agent_position(i, (position[b, i, 0], position[b, i, 1]))
                    rvo.set_agent_velocity(i, (velocity[b, i, 0], velocity[b, i, 1]))
                    rvo.set_agent_pref_velocity(i, (preferred[b, i, 0], preferred[b, i, 1]))
                else:
                    rvo.set_agent_position(i, self._parking(sim, i))
                    rvo.set_agent_velocity(i, (0.0, 0.0))
                    rvo.set_agent_pref_velocity(i, (0.0, 0.0))
            rvo.do_step()
            for i in np.flatnonzero(mine[b]).tolist():
                new_velocity[b, i] = rvo.get_agent_velocity(i).to_tuple()
        target = torch.from_numpy(new_velocity).to(state.velocity)
        accel = (target - state.velocity) / dt
        return torch.where(torch.from_numpy(mine).to(sim.device)[..., None], accel, 0.0)
