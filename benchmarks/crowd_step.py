"""Step time of the crowd: fixed social-force parameters and the trained NSP networks.

physics   = `nsp_env.physics.step` alone: neighbour search, theta from the parameter source (the
            NSP networks or constants), the three forces and the Euler update.
simulator = `CrowdSimulator.step`: physics + solid walls + pymunk contacts + the contact ledger
            + rewards and arrivals (what an env step costs without building observations).

The scene is the benchmark hall of `benchmarks.scenario` (constant density, 200 agents per
1000 x 1000 px); all B environments start from the same seeded starts and goals.

Models: the crowd model names of `nsp_env.crowd_models` ("nsp", "sf25", ...), and "nsp-bf16",
the NSP networks with ``CrowdConfig.network_precision = "bfloat16"`` (opt-in; the targets are
float32).
"""

from __future__ import annotations

import numpy as np
import torch

from benchmarks import scenario
from benchmarks.floor import nsp_macs
from benchmarks.timing import median_ms


def measure_step(model: str, n_agents: int, n_envs: int) -> dict:
    """Median (and mean) ms per 0.4 s step for one (model, N, B) configuration."""
    from nsp_env.crowd_models import make_crowd_model
    from nsp_env.env import CrowdConfig, CrowdSimulator
    from nsp_env.physics import step
    from nsp_env.routes import RouteConfig

    world = scenario.nsp_env_scene(n_agents)
    bf16 = model.endswith("-bf16")
    crowd = model.removesuffix("-bf16")
    config = CrowdConfig(
        n_agents=n_agents,
        max_steps=10**9,
        on_goal="respawn",
        network_precision="bfloat16" if bf16 else "float32",
        # The step as documented in docs/performance.md; routes cost apart (docs/routes.md).
        routes=RouteConfig(mode="straight"),
    )
    source, force_config = make_crowd_model(crowd, world, config)
    sim = CrowdSimulator(
        world, config, n_envs=n_envs, crowd_model=source, force_config=force_config
    )
    start, goal = scenario.starts_and_goals(n_agents)
    sim.reset(
        seed=0,
        positions_px=torch.tensor(start, dtype=torch.float32),
        goals_px=torch.tensor(goal, dtype=torch.float32),
    )
    for _ in range(5):
        sim.step()
    state = sim.state
    pairs = []

    def physics() -> None:
        pairs.append(len(step(state, sim.field, sim.crowd_model, sim.force_config).pairs))

    physics_ms, _ = median_ms(physics)
    simulator_ms, simulator_mean_ms = median_ms(sim.step)
    mean_pairs = float(np.mean(pairs))
    macs = macs_mean = 0
    network = getattr(sim.crowd_model, "model", None)
    if network is not None:  # the NSP networks; fixed parameters have no matrix products
        window, obs = sim.crowd_model.window, network.config.obs_len
        rows = n_agents * n_envs
        macs = nsp_macs(network, rows, mean_pairs)
        macs_mean = nsp_macs(network, rows, mean_pairs, (window - 1 + obs - 1) / window)
    return {
        "model": model,
        "N": n_agents,
        "B": n_envs,
        "physics_ms": round(physics_ms, 3),
        "simulator_ms": round(simulator_ms, 3),
        # The mean includes NSP's receding-window warm-up (7 LSTM steps per 12-step window,
        # fed one a step over the window's last 7 steps: NSPCrowdModel.incremental_warm).
        "simulator_mean_ms": round(simulator_mean_ms, 3),
        "pairs_per_agent": round(mean_pairs / (n_agents * n_envs), 2),
        # Multiply-adds of the networks per step (ordinary step; mean with the warm-up).
        "network_macs": macs,
        "network_macs_mean": macs_mean,
    }
