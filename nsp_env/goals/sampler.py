"""`GoalSampler`: K goals per pedestrian from its observed history and its scene, batched,
restricted to walkable cells, reproducible with a generator."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import torch
from torch import Tensor

from nsp_env.goals.endpoint_cvae import EndpointCVAE
from nsp_env.goals.frames import heading_frames, own_frame
from nsp_env.goals.terrain_patches import TerrainPatches
from nsp_env.goals.unet import GoalUNet
from nsp_env.goals.walkable import WalkableLookup
from nsp_env.scenes.scene import Scene

__all__ = ["GoalSampler", "best_of_k_goal_error", "heading_frames", "own_frame"]


class GoalSampler:
    """A trained goal model bound to the maps of the scenes it samples on.

    Args:
        model: the endpoint CVAE (`nsp_env.goals.endpoint_cvae`) or the U-Net
            (`nsp_env.goals.unet`); either provides ``draw`` and ``batch_loss``.
        scenes: the scenes, indexed like the ``scene_index`` passed to `sample`.
    """

    def __init__(
        self, model: EndpointCVAE | GoalUNet, scenes: Sequence[Scene] | Mapping[int, Scene]
    ):
        self.model = model.eval()
        cfg = model.config
        items = scenes.items() if isinstance(scenes, Mapping) else enumerate(scenes)
        model_m_per_px = getattr(cfg, "frame_m_per_px", None)
        #: ``[S]`` scene pixels per model pixel, by ``scene_index``: ones for a model that works
        #: in scene pixels, else model_m_per_px / the scene's metres per pixel.
        self.scene_px_per_model_px = torch.tensor(
            [
                1.0 if model_m_per_px is None else model_m_per_px / scene.metres_per_pixel
                for _, scene in sorted(items, key=lambda item: item[0])
            ],
            dtype=torch.float32,
        )
        # The same key order as TerrainPatches', which also checks the indices are 0..S-1.
        cells = (cfg.cell_px * self.scene_px_per_model_px).tolist()
        self.patches = TerrainPatches(scenes, cells, cfg.patch_cells)
        self.walkable = WalkableLookup(scenes)
        self.card: dict = {}

    @classmethod
    def from_checkpoint(
        cls, name_or_path: str | os.PathLike, scenes: Sequence[Scene] | Mapping[int, Scene]
    ) -> GoalSampler:
        """A shipped sampler by name (``"goals_sdd"``) or a ``.safetensors`` path."""
        from nsp_env.goals.checkpoint import load_goal_sampler
        from nsp_env.models.registry import resolve_checkpoint

        model, card = load_goal_sampler(resolve_checkpoint(name_or_path))
        sampler = cls(model, scenes)
        sampler.card = card
        return sampler

    @torch.no_grad()
    def sample(
        self,
        history_px: Tensor,
        scene_index: Tensor,
        k: int = 20,
        generator: torch.Generator | None = None,
        sigma: float | None = None,
        walkable_only: bool = True,
        condense: bool = True,
    ) -> Tensor:
        """``[k, A, 2]`` absolute goals, px, for histories ``[A, obs_len, 2]`` (px).

        Args:
            k: goals per pedestrian.
            generator: the source of every random draw (seeded: the same goals).
            sigma: the CVAE's z standard deviation (default: the one chosen on validation).
            walkable_only: keep the goals on walkable cells (for simulation: a goal inside a
                building pins an agent to its wall). The best-of-K protocol
                (`nsp_env.goals.training.protocol_goals`) follows the choice made on
                validation instead: 14 % of the true SDD endpoints lie on cells the masks call
                trees or structure, so SDD samples anywhere (docs/goals.md).
            condense: Y-net's test-time sampling, many draws condensed by k-means into k goals
                that cover the distribution (for best-of-K); else k independent draws.
        """
        cfg = self.model.config
        if history_px.ndim != 3 or history_px.shape[1:] != (cfg.obs_len, 2):
            raise ValueError(
                f"history must be [A, {cfg.obs_len}, 2] positions in px, got "
                f"{list(history_px.shape)}"
            )
        if not torch.isfinite(history_px).all():
            raise ValueError("history holds NaN or infinite positions")
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        history_px = history_px.to(torch.float32)
        return self.model.draw(
            self, history_px, scene_index, k, generator, sigma, walkable_only, condense
        )


def best_of_k_goal_error(goals: Tensor, truth: Tensor) -> Tensor:
    """``[A]`` distance of the closest of ``goals`` ``[K, A, 2]`` to ``truth`` ``[A, 2]``."""
    return torch.linalg.vector_norm(goals - truth[None], dim=-1).amin(0)


def start_from_windows(
    sampler: GoalSampler,
    history_px: Tensor,
    scene_index: Tensor,
    generator: torch.Generator | None = None,
) -> dict[str, Tensor]:
    """Reset options that start a crowd from dataset windows: each pedestrian at its last
    observed position with its last observed velocity, the crowd warmed up on its observed
    frames (``histories_px``: NSP's LSTMs see the window's 8 frames, as in prediction), heading
    to one goal drawn by ``sampler`` (an independent draw, walkable where possible).

    ``history_px`` ``[A, L, 2]`` holds frames the env's ``dt`` apart (0.4 s, the windows' 2.5
    fps, for NSP). Use as ``env.reset(seed=s, options=start_from_windows(sampler, history,
    scene_index, g))`` with ``env``'s scene the windows' scene and ``n_agents`` = A.
    """
    goals = sampler.sample(history_px, scene_index, 1, generator, condense=False)[0]
    return {"histories_px": history_px.clone(), "goals_px": goals}
