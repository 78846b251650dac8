"""Goal samplers: where pedestrians head (p_T), from their history and the scene's map.

`GoalSampler` wraps the endpoint CVAE (`nsp_env.goals.endpoint_cvae`); train one with
``nsp-env train --stage goals``.
"""

from nsp_env.goals.checkpoint import load_endpoint_cvae
from nsp_env.goals.endpoint_cvae import EndpointCVAE, EndpointCVAEConfig
from nsp_env.goals.sampler import GoalSampler, best_of_k_goal_error

__all__ = [
    "EndpointCVAE",
    "EndpointCVAEConfig",
    "GoalSampler",
    "best_of_k_goal_error",
    "load_endpoint_cvae",
]
