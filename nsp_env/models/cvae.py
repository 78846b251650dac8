"""The CVAE for the stochastic term alpha (paper Fig. 3, spec 4; PECNet-style).

alpha^{t+1} = p^{t+1}_GT - p-bar^{t+1}: what the deterministic NSP step misses. The CVAE learns
P(alpha | last 8 positions) with a 16-d Gaussian latent; at test time z ~ N(0, sigma^2 I) with
sigma = 1.3 (a standard deviation, as in the NSP code).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from nsp_env.models.config import NSPConfig
from nsp_env.models.networks import mlp


class AlphaCVAE(nn.Module):
    """E_past 16-512-256-16, E_bias 2-8-16-16, E_latent 32-8-50-32, D_latent 32-1024-512-1024-2."""

    def __init__(self, config: NSPConfig):
        super().__init__()
        self.config = config
        z, f = config.cvae_latent_dim, 16
        self.encode_past = mlp([2 * config.obs_len, 512, 256, f])
        self.encode_bias = mlp([2, 8, 16, 16])
        self.encode_latent = mlp([f + 16, 8, 50, 2 * z])
        self.decode = mlp([f + z, 1024, 512, 1024, 2])

    def past_features(self, history: Tensor) -> Tensor:
        """``[A, 16]`` from ``[A, 8, 2]`` absolute positions (translated to the window start)."""
        local = (history - history[:, :1]) * self.config.cvae_data_scale
        return self.encode_past(local.flatten(1))

    def forward(self, history: Tensor, alpha: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Training pass: (reconstructed alpha px ``[A, 2]``, mu ``[A, z]``, logvar ``[A, z]``)."""
        past = self.past_features(history)
        bias = self.encode_bias(alpha * self.config.cvae_data_scale)
        mu, logvar = self.encode_latent(torch.cat([past, bias], -1)).chunk(2, -1)
        noise = torch.randn_like(mu)
        z = mu + torch.exp(0.5 * logvar) * noise
        return self.decode(torch.cat([past, z], -1)) / self.config.cvae_data_scale, mu, logvar

    def sample(self, history: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """alpha-tilde ``[A, 2]`` px with z ~ N(0, sigma^2 I), drawn from ``generator``."""
        past = self.past_features(history)
        z = torch.randn(
            past.shape[0],
            self.config.cvae_latent_dim,
            generator=generator,
            device=past.device,
            dtype=past.dtype,
        )
        z = z * self.config.cvae_sigma
        return self.decode(torch.cat([past, z], -1)) / self.config.cvae_data_scale


def cvae_loss(
    alpha_hat: Tensor,
    alpha: Tensor,
    mu: Tensor,
    logvar: Tensor,
    scale: float,
    kl_weight: float = 1.0,
) -> Tensor:
    """Spec 4: sum of KL over agents and latent dims + mean squared error of scaled alpha."""
    kl = -0.5 * torch.sum(1 + logvar - mu.pow(2) - logvar.exp())
    recon = ((alpha_hat - alpha) * scale).pow(2).mean()
    return kl_weight * kl + recon
