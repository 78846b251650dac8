"""Crowd models by name: what drives the pedestrians of a `CrowdSimulator`.

* ``"sf25"``, ``"sf50"``: the hand-tuned social force (tau 0.5 s, k_nj 25 / 50, k_env 65).
* ``"nsp"``: the scene's shipped NSP checkpoint (`default_nsp_checkpoint`): on SDD-scale
  scenes ``sdd_crowd``, trained with the crossing term so that the crowd avoids collisions;
  ``"nsp:sdd"`` is the paper-objective reproduction; ``"nsp:<name or path.safetensors>"`` any.

NSP checkpoints are trained in map pixels: the SDD one in SDD pixels (about 0.03-0.04 m/px), for
SDD-scale scenes (the built-ins at 0.04 m/px and ``sdd/*``); on an ETH/UCY map, ``"nsp"`` is the
leave-one-out fold that held that scene out, trained in the ETH/UCY map pixels with the fold's
hyperparameters (as the paper evaluates each ETH/UCY scene). The physics hyperparameters (r_col,
r_env, ...) come from the checkpoint's own config.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from nsp_env.datasets.sgan import TEST_SCENE_FOLD
from nsp_env.errors import ConfigError
from nsp_env.physics.config import ForceConfig, force_config_for
from nsp_env.physics.parameters import SOCIAL_FORCE_PRESETS, ParameterSource
from nsp_env.scenes.scene import Scene

if TYPE_CHECKING:  # annotations only: the envs (above) import this module and read none of it
    from nsp_env.env.config import CrowdConfig

CROWD_MODELS = ("sf25", "sf50", "nsp")

#: ETH/UCY map -> the leave-one-out fold whose held-out test scene it shows (uni_examples, a
#: univ training video, shares the univ fold).
ETH_UCY_FOLD_OF_SCENE = {**TEST_SCENE_FOLD, "uni_examples": "univ"}


def default_nsp_checkpoint(scene: Scene) -> str:
    """The shipped checkpoint ``"nsp"`` means on ``scene``: ``eth_ucy_<fold>`` on the ETH/UCY map
    that fold held out (when shipped); elsewhere ``"sdd_crowd"``, the SDD model whose stage 2
    also learned to avoid on crossing windows (docs/nsp.md), else the paper-objective ``"sdd"``.
    """
    from nsp_env.models.registry import shipped_checkpoints

    shipped = shipped_checkpoints()
    prefix, _, name = scene.name.partition("/")
    fold = ETH_UCY_FOLD_OF_SCENE.get(name) if prefix == "eth_ucy" else None
    if fold is not None and f"eth_ucy_{fold}" in shipped:
        return f"eth_ucy_{fold}"
    return "sdd_crowd" if "sdd_crowd" in shipped else "sdd"


def default_crowd_model() -> str:
    """``"nsp"`` when the SDD NSP checkpoint is shipped, else ``"sf25"``."""
    from nsp_env.models.registry import shipped_checkpoints

    return "nsp" if "sdd" in shipped_checkpoints() else "sf25"


def make_crowd_model(
    name: str, scene: Scene, config: CrowdConfig
) -> tuple[ParameterSource, ForceConfig]:
    """(parameter source, force hyperparameters) for a crowd model name on a scene."""
    cap = config.max_desired_speed_mps
    cap_px = None if cap is None else cap / scene.metres_per_pixel
    if name in SOCIAL_FORCE_PRESETS:
        force = force_config_for(scene.hyperparameter_set, dt=config.dt, max_desired_speed=cap_px)
        return SOCIAL_FORCE_PRESETS[name], force
    if name == "nsp" or name.startswith("nsp:"):
        from nsp_env.models.checkpoint import load_nsp
        from nsp_env.models.crowd_model import NSPCrowdModel
        from nsp_env.models.registry import resolve_checkpoint

        checkpoint = name.partition(":")[2] or default_nsp_checkpoint(scene)
        model, _, _ = load_nsp(resolve_checkpoint(checkpoint))
        if abs(model.config.dt - config.dt) > 1e-9:
            raise ConfigError(
                f"the NSP checkpoint was trained at dt = {model.config.dt} s; run the crowd "
                f"at that time step (CrowdConfig.dt is {config.dt} s)"
            )
        crowd = NSPCrowdModel(model, precision=config.network_precision)
        return crowd, model.config.force_config(max_desired_speed=cap_px)
    raise ConfigError(
        f"unknown crowd model {name!r}; choose one of {', '.join(CROWD_MODELS)} "
        "or nsp:<checkpoint name or .safetensors path>"
    )
