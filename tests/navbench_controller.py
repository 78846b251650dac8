"""A ``module:callable`` controller for tests/test_navbench.py: brake to a stop."""

import numpy as np


def brake(observation, env):
    """Cancel the agent's velocity (the first two observation entries, m/s) within a step."""
    return np.clip(-observation[:2] / env.config.dt, -5.0, 5.0)
