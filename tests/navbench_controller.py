"""A ``module:callable`` controller for tests/test_navbench.py: brake to a stop."""

import numpy as np


def brake(observation, env):
    """Cancel the agent's velocity (the first two observation entries, m/s) within a step."""
    return np.clip(-observation[:2] / env.config.dt, -5.0, 5.0)


def brake_batch(observations, env):
    """The social task's batch form: cancel every controlled agent's velocity (read from the
    simulator, world axes, m/s) within a step."""
    v = env.sim.state.velocity[:, 0].double().numpy() * env.scene.metres_per_pixel
    return np.clip(-v / env.config.dt, -5.0, 5.0)
