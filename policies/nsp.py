"""`NSPPolicy`: the trained NSP-SFM networks as a policy (tau, k_nj, k_env each step, CVAE alpha).

The Goal-Network gives every agent its relaxation time tau, the Collision-Network a repulsion
strength k_nj for every neighbour pair, and the learned k_env scales the environment force; the
physics core turns them into forces (`nsp_env.physics.step`). As a background policy the
simulator uses the policy's parameter source as its crowd model, so the forces are computed once.

History and warm-up (documented choices, those of `nsp_env.models.crowd_model.NSPCrowdModel`):

* NSP's LSTMs expect 8 observed frames. An agent that starts without them (every simulated
  agent at ``reset``) gets a straight-line history at its start velocity,
  p(-7 + m) = p - (7 - m) dt v, fed to both LSTMs (frames 1..7); its first point is the origin
  of the translated coordinates.
* Real histories can replace it: the ``histories_px`` reset option of the simulator and the env
  (or `NSPPolicy.warm_start`, `policies.base.reset_from_histories`), e.g. to start from a dataset
  window's 8 observed frames.
* Receding window: every 12 steps the LSTMs are zeroed and warmed up again on each agent's last
  8 positions, which become its new origin (NSP is trained on 12-step rollouts).
* An agent reset mid-episode (``reset`` with a subset of slots) gets the straight-line history
  and fresh LSTM states of its own; the other agents keep theirs.

Stochasticity: with ``stochastic=True`` the CVAE draws alpha ~ p(alpha | last 8 positions) with
z ~ N(0, 1.3^2 I) every step, from the environment's generator, so a seeded run is reproducible;
the simulator adds alpha to the new positions (velocity by finite difference, as in NSP).
"""

from __future__ import annotations

import os

import torch
from torch import Tensor

from nsp_env.env.simulator import CrowdSimulator
from nsp_env.errors import ConfigError
from nsp_env.models.crowd_model import NSPCrowdModel
from nsp_env.models.cvae import AlphaCVAE
from nsp_env.models.networks import NSPModel
from nsp_env.physics.config import ForceConfig
from nsp_env.physics.neighbours import NeighbourPairs
from nsp_env.physics.parameters import ForceParameters
from nsp_env.physics.state import CrowdState
from policies.base import ForceModelPolicy, expand_histories, straight_history


class NSPParameterSource(NSPCrowdModel):
    """`NSPCrowdModel` plus real-history warm starts, per-agent resets and the CVAE's history.

    ``_synced`` remembers which state the 8-frame history ends at, so `current_history` is right
    whether it is asked before the physics step (fast path) or after ``parameters`` ran.
    """

    def __init__(
        self,
        model: NSPModel,
        window: int = 12,
        precision: str = "float32",
        incremental_warm: bool = True,
    ):
        super().__init__(model, window, precision, incremental_warm)
        self._synced: Tensor | None = None

    @torch.no_grad()
    def reset(self, state: CrowdState, env_mask: Tensor | None = None) -> None:
        super().reset(state, env_mask)
        self._synced = state.position

    @torch.no_grad()
    def parameters(self, state: CrowdState, pairs: NeighbourPairs) -> ForceParameters:
        theta = super().parameters(state, pairs)
        self._synced = state.position
        return theta

    def _ensure(self, state: CrowdState) -> None:
        if self._history is None or self._history.shape[0] != state.n_envs * state.n_agents:
            self.reset(state)

    @torch.no_grad()
    def current_history(self, state: CrowdState) -> Tensor:
        """``[B * N, 8, 2]`` every agent's last 8 positions ending at ``state``, absolute px."""
        self._ensure(state)
        if self._synced is state.position:
            return self._history
        return torch.cat([self._history[:, 1:], state.position.reshape(-1, 1, 2)], 1)

    @torch.no_grad()
    def warm_start(self, histories: Tensor, state: CrowdState) -> None:
        super().warm_start(histories, state)
        self._synced = state.position

    @torch.no_grad()
    def reset_agents(self, state: CrowdState, agents: Tensor) -> None:
        """Restart only the slots in ``agents`` ``[B, N]`` with a straight-line warm-up."""
        self._ensure(state)
        rows = agents.reshape(-1).nonzero(as_tuple=True)[0]
        if rows.numel() == 0:
            return
        position = state.position.reshape(-1, 2)[rows]
        velocity = state.velocity.reshape(-1, 2)[rows]
        # If this state was already fed, the history must end at it; otherwise the next
        # `parameters` call appends and feeds it, so the history ends one step earlier.
        lag0 = 0 if self._synced is state.position else 1
        history = straight_history(position, velocity, self.config.obs_len, self.config.dt, lag0)
        fresh, origin = self.inference.encoders.warm(history)
        self._history = self._history.index_copy(0, rows, history)
        self.origin = self.origin.index_copy(0, rows, origin)
        self.encoder_state = tuple(
            s.index_copy(1, rows, n) for s, n in zip(self.encoder_state, fresh, strict=True)
        )
        self._resync_shadow()  # the next window's warm-up sees the new histories


class NSPPolicy(ForceModelPolicy):
    """NSP-SFM as a policy: Goal- and Collision-Network theta through the physics core.

    Args:
        model: the trained (deterministic) networks and k_env.
        cvae: the alpha CVAE; needed when ``stochastic``.
        stochastic: add the CVAE's alpha every step (drawn from the environment's generator).
        window: receding-window length, steps (12: NSP's prediction horizon).
        precision: the networks' matrix products, "float32" or the opt-in "bfloat16"
            (`nsp_env.models.fused`).
    """

    def __init__(
        self,
        model: NSPModel,
        cvae: AlphaCVAE | None = None,
        stochastic: bool = False,
        window: int = 12,
        precision: str = "float32",
    ):
        if stochastic and cvae is None:
            raise ConfigError(
                "stochastic=True needs the CVAE; this checkpoint has none (train stage 'cvae')"
            )
        super().__init__(NSPParameterSource(model, window, precision))
        self.model = model.eval()
        self.cvae = None if cvae is None else cvae.eval()
        self.stochastic = bool(stochastic)
        self.generator: torch.Generator | None = None
        self.card: dict = {}

    @classmethod
    def from_checkpoint(
        cls,
        name_or_path: str | os.PathLike = "sdd",
        stochastic: bool = False,
        window: int = 12,
        device: str | torch.device = "cpu",
        precision: str = "float32",
    ) -> NSPPolicy:
        """Load a shipped checkpoint by name (``"sdd"``) or a ``.safetensors`` path."""
        from nsp_env.models.checkpoint import load_nsp
        from nsp_env.models.registry import resolve_checkpoint

        model, cvae, card = load_nsp(resolve_checkpoint(name_or_path), device=device)
        policy = cls(model, cvae, stochastic=stochastic, window=window, precision=precision)
        policy.card = card
        return policy

    def force_config(self, **overrides) -> ForceConfig:
        """The checkpoint's physics hyperparameters (r_col, omega, r_env, ...) for the simulator."""
        return self.model.config.force_config(**overrides)

    def _check(self, sim: CrowdSimulator) -> None:
        if abs(self.model.config.dt - sim.config.dt) > 1e-9:
            raise ConfigError(
                f"the NSP model was trained at dt = {self.model.config.dt} s; run the crowd at "
                f"that time step (CrowdConfig.dt is {sim.config.dt} s)"
            )

    def reset(self, sim: CrowdSimulator, agents: Tensor, generator: torch.Generator) -> None:
        """A new episode (all live slots) or new agents in a running one (a subset)."""
        self._check(sim)
        self.generator = generator
        source = self.parameter_source
        state = sim.state
        partial = (
            sim.step_count > 0  # at step 0 a new episode starts for everyone
            and source._history is not None
            and source._history.shape[0] == state.n_envs * state.n_agents
            and bool((state.alive & ~agents).any())
        )
        if partial:
            source.reset_agents(state, agents)
        else:
            source.reset(state)

    def warm_start(self, sim: CrowdSimulator, histories: Tensor) -> None:
        """Start every slot from real positions ``[B, N, 8, 2]`` (or ``[N, 8, 2]``) ending now."""
        self._check(sim)
        if self.generator is None:
            self.generator = sim.generator
        h = expand_histories(histories, sim.n_envs, sim.n_agents)
        self.parameter_source.warm_start(h[..., -self.model.config.obs_len :, :], sim.state)

    @torch.no_grad()
    def alpha(self, sim: CrowdSimulator) -> Tensor | None:
        """``[B, N, 2]`` px: the CVAE's sample for this step (None when deterministic)."""
        if not self.stochastic:
            return None
        state = sim.state
        history = self.parameter_source.current_history(state)
        generator = self.generator if self.generator is not None else sim.generator
        alpha = self.cvae.sample(history, generator).view(state.n_envs, state.n_agents, 2)
        return torch.where(state.alive[..., None], alpha, 0.0)
