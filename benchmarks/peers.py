"""The peer simulators on nsp-env's benchmark scenario (`benchmarks.scenario`), when installed.

The same hall, pillars, starts and goals (in metres), walking at 1.3 m/s. ``walls=False`` drops
the pillars and outline (PySocialForce's obstacle force costs per obstacle segment).

* PySocialForce (numpy + numba): one ``step`` with ``step_width`` = 0.4 s, our dt.
* JuPedSim's social force model (C++): ``iterate`` at its recommended dt = 0.01 s; 40
  iterations make one simulated 0.4 s, the unit the ratios are taken in.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import tempfile
from pathlib import Path

import numpy as np

from benchmarks import scenario
from benchmarks.timing import median_ms

SPEED_MPS, DT_S = 1.3, 0.4


def available(name: str) -> bool:
    """Whether a peer package can be imported."""
    return importlib.util.find_spec(name) is not None


def _metres(n_agents: int):
    """Starts, goals (``[N, 2]`` m), the hall's side (m) and its pillars as (x0, x1, y0, y1) m."""
    start, goal = scenario.starts_and_goals(n_agents)
    m = scenario.METRES_PER_PIXEL
    side = scenario.side_px(n_agents) * m
    pillars = [tuple(v * m for v in box) for box in scenario.pillars_px(scenario.side_px(n_agents))]
    return start * m, goal * m, side, pillars


def pysocialforce_step(n_agents: int, walls: bool = True) -> dict:
    """Median ms per PySocialForce step (0.4 s) for N agents in the hall (child process only:
    pysocialforce opens ``file.log`` in the working directory on import, so this runs there in a
    temporary folder)."""
    os.chdir(tempfile.mkdtemp(prefix="pysocialforce-"))
    # pysocialforce sets the root logger to DEBUG on import (matplotlib and numba then log
    # every step of their set-up); this child process keeps only warnings.
    logging.disable(logging.INFO)
    import pysocialforce as psf
    import toml
    from pysocialforce.utils.config import DefaultConfig

    start, goal, side, pillars = _metres(n_agents)
    heading = goal - start
    velocity = SPEED_MPS * heading / np.linalg.norm(heading, axis=1, keepdims=True)
    state = np.concatenate([start, velocity, goal], 1)
    obstacles = None
    if walls:  # line segments (x0, x1, y0, y1): the hall's outline and every pillar's edges
        boxes = [(0.0, side, 0.0, side), *pillars]
        obstacles = [
            seg
            for x0, x1, y0, y1 in boxes
            for seg in ([x0, x1, y0, y0], [x0, x1, y1, y1], [x0, x0, y0, y1], [x1, x1, y0, y1])
        ]
    # The package's defaults, with our time step and without the (unused) group forces.
    settings = DefaultConfig().config
    settings["scene"].update(step_width=DT_S, enable_group=False)
    with tempfile.TemporaryDirectory() as folder:
        config = Path(folder) / "config.toml"
        config.write_text(toml.dumps(settings))
        simulator = psf.Simulator(state, groups=None, obstacles=obstacles, config_file=config)
        ms, _ = median_ms(lambda: simulator.step(1), min_repeats=5)
    return {"peer": "PySocialForce", "N": n_agents, "walls": walls, "ms_per_0.4s": round(ms, 3)}


def jupedsim_step(n_agents: int, walls: bool = True) -> dict:
    """Median ms per simulated 0.4 s (40 iterations of 0.01 s) of JuPedSim's social force model."""
    import jupedsim as jps
    import shapely

    start, goal, side, pillars = _metres(n_agents)
    hall = shapely.box(0.0, 0.0, side, side)
    if walls:
        hall = hall.difference(
            shapely.union_all([shapely.box(x0, y0, x1, y1) for x0, x1, y0, y1 in pillars])
        )
    simulation = jps.Simulation(model=jps.SocialForceModel(), geometry=hall, dt=0.01)
    for p, q in zip(start, goal, strict=True):
        stage = simulation.add_waypoint_stage(tuple(q), 0.5)
        journey = simulation.add_journey(jps.JourneyDescription([stage]))
        simulation.add_agent(
            jps.SocialForceModelAgentParameters(
                journey_id=journey,
                stage_id=stage,
                position=tuple(p),
                orientation=tuple((q - p) / np.linalg.norm(q - p)),
                desired_speed=SPEED_MPS,
            )
        )
    per_iteration, _ = median_ms(simulation.iterate, min_repeats=50)
    return {
        "peer": "JuPedSim SFM",
        "N": n_agents,
        "walls": walls,
        "ms_per_iteration": round(per_iteration, 4),
        "ms_per_0.4s": round(per_iteration * round(DT_S / 0.01), 3),
    }
