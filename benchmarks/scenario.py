"""The benchmark scenario, shared by nsp-env and the peer simulators.

A square hall at constant density: 200 agents per 1000 x 1000 px (40 m x 40 m at 0.04 m/px,
the density at which the issue's arithmetic floor counts K = 1.9 real neighbours per agent), so
the side grows as sqrt(N). A 0.32 m wall runs round it and 1.6 m square pillars stand on a 10 m
lattice, so the environment force has work to do. Agents start on distinct cells of a 1.5 m
lattice (jittered, never overlapping, as JuPedSim requires) and head to uniform random goals on
free floor; in nsp-env they respawn at a new goal on arrival, so the density holds.
"""

from __future__ import annotations

import math

import numpy as np

METRES_PER_PIXEL = 0.04
AGENTS_PER_MPX = 200
WALL_PX, PILLAR_PX, PILLAR_SPACING_PX = 8, 40, 250


def side_px(n_agents: int) -> int:
    """Side of the hall for N agents, px."""
    return int(round(1000 * math.sqrt(n_agents / AGENTS_PER_MPX)))


def pillars_px(side: int) -> list[tuple[int, int, int, int]]:
    """Pillars as (x0, x1, y0, y1) pixel boxes, [x0, x1) x [y0, y1)."""
    centres = np.arange(PILLAR_SPACING_PX // 2, side - PILLAR_SPACING_PX // 4, PILLAR_SPACING_PX)
    half = PILLAR_PX // 2
    return [(x - half, x + half, y - half, y + half) for y in centres for x in centres]


def obstacle_mask(n_agents: int) -> np.ndarray:
    """``[H, W]`` bool: the wall ring and the pillars."""
    side = side_px(n_agents)
    mask = np.zeros((side, side), dtype=bool)
    mask[:WALL_PX], mask[-WALL_PX:], mask[:, :WALL_PX], mask[:, -WALL_PX:] = True, True, True, True
    for x0, x1, y0, y1 in pillars_px(side):
        mask[y0:y1, x0:x1] = True
    return mask


def starts_and_goals(n_agents: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``[N, 2]`` starts and goals in px (x = column, y = row), off every obstacle by >= 0.5 m."""
    g = np.random.default_rng(seed)
    mask = obstacle_mask(n_agents)
    clearance = int(0.5 / METRES_PER_PIXEL)
    # Free cells at least `clearance` px from any obstacle (a box dilation).
    import cv2

    kernel = np.ones((2 * clearance + 1, 2 * clearance + 1), np.uint8)
    blocked = cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)
    side = mask.shape[0]
    step = 1.5 / METRES_PER_PIXEL
    axis = np.arange(step, side - step, step)
    lattice = np.stack(np.meshgrid(axis, axis), -1).reshape(-1, 2)
    free = ~blocked[lattice[:, 1].astype(int), lattice[:, 0].astype(int)]
    lattice = lattice[free]
    if n_agents > len(lattice):
        raise ValueError(f"at most {len(lattice)} agents fit the benchmark hall, got {n_agents}")
    start = lattice[g.choice(len(lattice), n_agents, replace=False)]
    start = start + g.uniform(-0.25, 0.25, start.shape) / METRES_PER_PIXEL
    rows, cols = np.nonzero(~blocked)
    pick = g.choice(len(rows), n_agents)
    goal = np.stack([cols[pick], rows[pick]], -1) + 0.5
    return start, goal


def nsp_env_scene(n_agents: int):
    """The hall as an nsp-env `Scene` (floor/wall labels of the built-in scenes)."""
    from nsp_env.scenes.builtin import BUILTIN_AGENT_RADIUS_PX, FLOOR, FLOOR_WALL_LABELS, WALL
    from nsp_env.scenes.scene import Scene

    mask = obstacle_mask(n_agents)
    labels = np.where(mask, WALL, FLOOR).astype(np.uint8)
    return Scene(
        name=f"benchmark-hall-{n_agents}",
        labels=labels,
        label_specs=FLOOR_WALL_LABELS,
        metres_per_pixel=METRES_PER_PIXEL,
        spawn_mask=~mask,
        goal_mask=~mask,
        agent_radius_px=BUILTIN_AGENT_RADIUS_PX,
        hyperparameter_set="sdd",
    )
