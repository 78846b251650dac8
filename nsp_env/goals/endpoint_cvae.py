"""The endpoint CVAE goal sampler: p_T given the observed history and a local terrain patch.

A conditional VAE on the destination alone (in the spirit of PECNet's endpoint VAE), the light
alternative to the paper's U-Net Goal Sampling Network (spec 5). Everything is in a pedestrian's
own frame: the origin is its last observed position p_7 and lengths are divided by
``length_scale_px``. With ``frame_m_per_px`` set, that frame is also scaled to a common
resolution (one model pixel = ``frame_m_per_px`` metres on every map), so that pedestrians and
terrain look the same size on maps drawn at different scales (ETH/UCY: 0.020-0.045 m/px).

* condition c = [MLP(history offsets p_t - p_7, t < 7), CNN(terrain patch around p_7)]
* encoder q(z | c, p_T - p_7) = N(mu, diag(sigma^2)), prior N(0, I), z of ``latent_dim``
* decoder p_T - p_7 = MLP(c, z)
* loss ||p_T_hat - p_T||^2 / (2 recon_sigma^2) + KL(q || N(0, I))
* sampling: z ~ N(0, sample_sigma^2 I); ``sample_sigma`` is chosen on the validation split
  (best-of-K goal error), the truncation trick of PECNet in its simplest form. For a
  best-of-K protocol ``candidates`` goals are drawn and condensed by k-means into the K kept
  (Y-net's test-time sampling, `nsp_env.goals.condense`); otherwise K independent draws.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor, nn

from nsp_env.goals.condense import candidates_needed, pick_goals
from nsp_env.goals.frames import heading_frames, own_frame
from nsp_env.goals.terrain_patches import PATCH_CHANNELS
from nsp_env.models.dict_config import DictConfig

FORMAT = "nsp-env/goal-sampler-endpoint-cvae"
SCHEMA_VERSION = 1
#: Rows (draws x pedestrians) the decoder takes at once when sampling: about 1 GB of activations.
DECODE_ROWS = 1 << 19


@dataclasses.dataclass(frozen=True)
class EndpointCVAEConfig(DictConfig):
    """Sizes and scales of the endpoint CVAE.

    Attributes:
        obs_len, pred_len: observed frames (8) and frames to the goal (12).
        length_scale_px: positions are divided by this before entering the networks, px.
        cell_px, patch_cells: terrain patch: cell side (px) and cells per side.
        hidden_dim, latent_dim: MLP width and size of z.
        recon_sigma_px: sigma of the Gaussian likelihood of p_T, px (weighs l_recon vs KL).
        sample_sigma: standard deviation of z at sampling time.
        candidates, kmeans_iters: test-time sampling: goals drawn per pedestrian and Lloyd
            iterations condensing them into the K kept.
        best_of_k_walkable: whether the best-of-K protocol keeps goals on walkable cells;
            chosen on validation with ``sample_sigma`` (it depends on how well the dataset's
            maps fit where people walk).
        frame_m_per_px: metres per model pixel: when set, every px length above
            (``length_scale_px``, ``cell_px``, ``recon_sigma_px``) is a model pixel of this
            many metres, whatever the scene's resolution; None: the scene's own pixels.
    """

    obs_len: int = 8
    pred_len: int = 12
    length_scale_px: float = 100.0
    cell_px: float = 16.0
    patch_cells: int = 40
    hidden_dim: int = 256
    latent_dim: int = 16
    recon_sigma_px: float = 10.0
    sample_sigma: float = 1.0
    candidates: int = 300
    kmeans_iters: int = 10
    best_of_k_walkable: bool = False
    frame_m_per_px: float | None = None


def _mlp(*dims: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(dims[:-1], dims[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if i < len(dims) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class EndpointCVAE(nn.Module):
    """The networks; see the module docstring. Inputs are in the pedestrian's own frame."""

    def __init__(self, config: EndpointCVAEConfig = EndpointCVAEConfig()) -> None:
        super().__init__()
        self.config = config
        h, zdim = config.hidden_dim, config.latent_dim
        self.history = _mlp(2 * (config.obs_len - 1), h, h)
        self.terrain = nn.Sequential(
            nn.Conv2d(PATCH_CHANNELS, 16, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.AdaptiveAvgPool2d(4),
            nn.Flatten(),
            nn.Linear(64 * 16, h),
            nn.ReLU(),
        )
        self.encoder = _mlp(2 * h + 2, h, 2 * zdim)
        self.decoder = _mlp(2 * h + zdim, h, h, 2)

    def condition(self, offsets: Tensor, patches: Tensor) -> Tensor:
        """c from history offsets ``[A, obs_len - 1, 2]`` (scaled) and patches."""
        return torch.cat([self.history(offsets.flatten(1)), self.terrain(patches)], -1)

    def forward(self, offsets: Tensor, patches: Tensor, goal: Tensor) -> tuple[Tensor, ...]:
        """(reconstructed goal, mu, logvar); ``goal`` ``[A, 2]`` scaled, own frame."""
        c = self.condition(offsets, patches)
        mu, logvar = self.encoder(torch.cat([c, goal], -1)).chunk(2, -1)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        return self.decoder(torch.cat([c, z], -1)), mu, logvar

    def loss(self, offsets: Tensor, patches: Tensor, goal: Tensor) -> Tensor:
        """l_recon + KL, averaged over pedestrians."""
        recon, mu, logvar = self(offsets, patches, goal)
        sigma = self.config.recon_sigma_px / self.config.length_scale_px
        l_recon = (recon - goal).square().sum(-1) / (2 * sigma**2)
        kl = -0.5 * (1 + logvar - mu.square() - logvar.exp()).sum(-1)
        return (l_recon + kl).mean()

    def sample(
        self,
        offsets: Tensor,
        patches: Tensor,
        k: int,
        generator: torch.Generator | None = None,
        sigma: float | None = None,
    ) -> Tensor:
        """``[k, A, 2]`` goals (scaled, own frame) for z ~ N(0, sigma^2 I)."""
        sigma = self.config.sample_sigma if sigma is None else sigma
        c = self.condition(offsets, patches)
        a = c.shape[0]
        z = torch.randn(k, a, self.config.latent_dim, generator=generator, dtype=c.dtype) * sigma
        # Decoded a block of pedestrians at a time: k x A rows of [c, z] would take 300 x 24k x
        # 528 floats (15 GB) on the univ test windows. Blocks change no number.
        block = max(1, DECODE_ROWS // k)
        return torch.cat(
            [
                self.decoder(
                    torch.cat([c[i : i + block].expand(k, -1, -1), z[:, i : i + block]], -1)
                )
                for i in range(0, a, block)
            ],
            1,
        )

    # -- the goal-sampler interface (`GoalSampler`, the training loop): absolute pixels --------
    def _inputs(self, context, history_px: Tensor, scene_index: Tensor, mirror=None):
        """(frames ``[A, 2, 2]``, length unit ``[A, 1]`` px, scaled history offsets, terrain
        patches) in each pedestrian's own frame; the unit is ``length_scale_px`` model pixels
        expressed in the pedestrian's scene pixels."""
        frames = heading_frames(history_px, mirror)
        scale = context.scene_px_per_model_px[scene_index]  # [A]
        unit = (self.config.length_scale_px * scale)[:, None]
        offsets = own_frame(history_px, frames, unit[:, :, None])
        # The patches' cells are already cell_px model pixels on every scene (`GoalSampler`).
        patches = context.patches(scene_index, history_px[:, -1], frames)
        return frames, unit, offsets, patches

    def batch_loss(
        self, context, history_px: Tensor, goal_px: Tensor, scene_index: Tensor, mirror: Tensor
    ) -> Tensor:
        """`loss` in each pedestrian's (randomly mirrored) own frame."""
        frames, unit, offsets, patches = self._inputs(context, history_px, scene_index, mirror)
        local_goal = torch.einsum("aji,aj->ai", frames, goal_px - history_px[:, -1])
        return self.loss(offsets, patches, local_goal / unit)

    def draw(
        self,
        context,
        history_px: Tensor,
        scene_index: Tensor,
        k: int,
        generator: torch.Generator | None = None,
        sigma: float | None = None,
        walkable_only: bool = True,
        condense: bool = True,
    ) -> Tensor:
        """``[k, A, 2]`` goals from draws of z (`nsp_env.goals.condense.pick_goals`):
        ``candidates`` draws condensed by k-means, or k independent draws."""
        cfg = self.config
        frames, unit, offsets, patches = self._inputs(context, history_px, scene_index)
        n = candidates_needed(k, condense, walkable_only, cfg.candidates)
        draws = self.sample(offsets, patches, n, generator, sigma)
        goals = history_px[:, -1] + torch.einsum("aij,kaj->kai", frames, draws) * unit
        return pick_goals(
            goals,
            k,
            lambda xy: context.walkable(scene_index, xy),
            condense,
            walkable_only,
            cfg.kmeans_iters,
        )
