"""The task layer: what an episode asks of an agent, as pure batched functions.

The simulator moves the crowd; these functions say what the motion means for RL, over
``[B, N, ...]`` tensors and without state of their own, so that every env (the PettingZoo
`CrowdEnv`, `CrowdNavEnv`, `CrowdNavVectorEnv`) composes the same task with the same physics:

* `arrival`: has an agent reached its goal disc during a step (the step's segment, not only its
  end point, against the disc);
* `reward`: the per-step reward terms of `RewardConfig`;
* `episode`: termination and truncation flags from arrivals, contacts and step counters.
"""

from nsp_env.task.arrival import ARRIVAL_MODES, endpoint_arrival, reached_goal, swept_arrival
from nsp_env.task.episode import episode_end, truncated_at
from nsp_env.task.reward import discomfort_penalty, navigation_reward

__all__ = [
    "ARRIVAL_MODES",
    "discomfort_penalty",
    "endpoint_arrival",
    "episode_end",
    "navigation_reward",
    "reached_goal",
    "swept_arrival",
    "truncated_at",
]
