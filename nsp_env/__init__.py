"""nsp-env: a PettingZoo crowd environment driven by Neural Social Physics (NSP-SFM)."""

from nsp_env import crowd_v0
from nsp_env.env import CrowdConfig, CrowdEnv, CrowdSimulator
from nsp_env.env.registration import CrowdNavEnv  # also registers nsp_env/CrowdNav-v0
from nsp_env.scenes import Scene, load_scene

__version__ = "0.1.0"

__all__ = [
    "CrowdConfig",
    "CrowdEnv",
    "CrowdNavEnv",
    "CrowdSimulator",
    "Scene",
    "__version__",
    "crowd_v0",
    "load_scene",
]
