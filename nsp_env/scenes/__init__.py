"""Scenes: label maps with units, spawn and goal regions (see `Scene`).

`load_scene` accepts a built-in name (`BUILTIN_SCENES`), ``"sdd/<video>"``, ``"eth_ucy/<scene>"``,
a custom scene YAML path (docs/scenes.md) or a `Scene`; `list_scenes` lists what is available.
"""

from nsp_env.scenes.builtin import BUILTIN_SCENES, load_builtin_scene
from nsp_env.scenes.custom import load_custom_scene
from nsp_env.scenes.eth_ucy import ETH_UCY_SCENES, load_eth_ucy_scene
from nsp_env.scenes.loader import list_scenes, load_scene
from nsp_env.scenes.scene import (
    DatasetNotFoundError,
    LabelSpec,
    Scene,
    SceneError,
    Terrain,
    boundary_band,
)
from nsp_env.scenes.sdd import SDD_LABELS, load_sdd_scene

__all__ = [
    "BUILTIN_SCENES",
    "ETH_UCY_SCENES",
    "SDD_LABELS",
    "DatasetNotFoundError",
    "LabelSpec",
    "Scene",
    "SceneError",
    "Terrain",
    "boundary_band",
    "list_scenes",
    "load_builtin_scene",
    "load_custom_scene",
    "load_eth_ucy_scene",
    "load_scene",
    "load_sdd_scene",
]
