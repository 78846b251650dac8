"""The trained NSP networks as the environment's parameter source (tau, k_nj, k_env each step).

NSP is trained on 20-frame windows: 8 observed frames warm its LSTMs up and positions are
expressed relative to the window's first frame. A simulated pedestrian has no such history, and
an episode lasts far longer than 12 steps, so (documented choices):

* **Warm-up at reset**: a synthetic straight-line history at the start velocity, p(-7 + m) =
  p - (7 - m) dt v for m = 1..7, is fed to both LSTMs, and the origin is its first point.
  Real observed frames replace it (`NSPCrowdModel.warm_start`; the simulator's and the env's
  ``histories_px`` reset option), e.g. a dataset window's 8 observed frames.
* **Receding window**: every ``window`` steps (12, the prediction horizon NSP is trained on) the
  LSTMs are zeroed and warmed up again on each agent's actual last 8 positions, which also become
  its new origin. This keeps the inputs in the range the networks were trained on.

The re-warm is computed incrementally (``incremental_warm``, the default): frame m of the next
window's history is known ``8 - 1 - m`` steps before the window ends, so a second ("shadow")
pair of LSTM states is fed one frame per step over the window's last 7 steps, and at the
window's end it replaces the state. The inputs, shapes and kernels are those of the one-shot
warm-up, so the result is bit for bit the same (tests compare both); a step does at most two
LSTM steps instead of seven at once every 12th step (the same total).
"""

from __future__ import annotations

import torch
from torch import Tensor

from nsp_env.models.fused import NSPInference
from nsp_env.models.networks import LSTMState, NSPModel
from nsp_env.physics.neighbours import NeighbourPairs
from nsp_env.physics.parameters import ForceParameters
from nsp_env.physics.state import CrowdState


def straight_history(
    position: Tensor, velocity: Tensor, length: int, dt: float, lag0: int = 0
) -> Tensor:
    """``[..., length, 2]`` synthetic past at constant velocity ending ``lag0`` steps ago.

    Frame m is p - (length - 1 - m + lag0) dt v: the warm-up NSP and the predictors use for an
    agent that starts without observed frames.
    """
    lag = torch.arange(
        length - 1 + lag0, lag0 - 1, -1, dtype=position.dtype, device=position.device
    )
    return position.unsqueeze(-2) - (lag * dt)[:, None] * velocity.unsqueeze(-2)


class NSPCrowdModel:
    """A `ParameterSource` backed by a trained `NSPModel` (batched over all agents).

    Inference runs through `NSPInference` (both encoders in one op, blocked decoders; matrix
    products in ``precision``, "float32" or the opt-in "bfloat16"); the encoders' state is
    ``encoder_state`` = (h, c), each ``[2, B * N, H]`` (goal, collision).
    """

    def __init__(
        self,
        model: NSPModel,
        window: int = 12,
        precision: str = "float32",
        incremental_warm: bool = True,
    ):
        self.model = model.eval()
        self.config = model.config
        self.window = int(window)
        self.inference = NSPInference(self.model, precision)
        self._history: Tensor | None = None
        # The shadow warm-up needs the next window's first frame before the window ends.
        self.incremental_warm = bool(incremental_warm) and self.window >= self.config.obs_len
        self._shadow: tuple[Tensor, Tensor] | None = None
        self._shadow_origin: Tensor | None = None

    # -- state -----------------------------------------------------------------------------
    @property
    def goal_state(self) -> LSTMState:
        """(h, c) ``[B * N, H]`` of the Goal-Network encoder (for inspection)."""
        return self.encoder_state[0][0], self.encoder_state[1][0]

    @property
    def col_state(self) -> LSTMState:
        """(h, c) ``[B * N, H]`` of the Collision-Network encoder (for inspection)."""
        return self.encoder_state[0][1], self.encoder_state[1][1]

    def _warm(self, history: Tensor) -> None:
        """Zero the LSTMs and feed frames 1..7 of ``history`` ``[A, 8, 2]`` (absolute px)."""
        self.encoder_state, self.origin = self.inference.encoders.warm(history)
        self.steps_since_warm = 0
        self._shadow = self._shadow_origin = None

    @property
    def _shadow_lead(self) -> int:
        """``steps_since_warm`` at which the newest history frame is the next window's frame 0."""
        return self.window - (self.config.obs_len - 1)

    def _feed_shadow(self, rows: Tensor | None = None) -> None:
        """Start or advance the next window's warm-up on the history's newest frame, exactly as
        `EncoderPair.warm` feeds that frame (position relative to frame 0, finite-difference
        velocity). ``rows`` ``[A]`` bool: only these rows took a new frame this step (the
        others, just restarted, skip it and keep their shadow)."""
        encoders = self.inference.encoders
        if self.steps_since_warm == self._shadow_lead:
            self._shadow_origin = self._history[:, -1]
            self._shadow = encoders.initial_state(self._history.shape[0], self._history)
            return
        newest, previous = self._history[:, -1], self._history[:, -2]
        local = newest - self._shadow_origin
        velocity = (newest - previous) / encoders.dt
        fed = encoders.step(local, velocity, self._shadow)
        if rows is not None:
            keep = ~rows[None, :, None]
            fed = tuple(
                torch.where(keep, old, new) for old, new in zip(self._shadow, fed, strict=True)
            )
        self._shadow = fed

    def _resync_shadow(self, rows: Tensor | None = None) -> None:
        """Recompute the shadow warm-up from the history after rows of it were replaced outside
        the frame-by-frame feed (per-agent or per-environment resets, entrants). ``rows``
        ``[A]`` bool: only those (the others' shadow is still their history's); None: all
        rows, so that the products keep the shapes of the one-shot warm-up (bit for bit)."""
        if not self.incremental_warm or self._shadow is None:
            return  # no shadow yet: it starts from the history when frame 0 arrives
        fed = self.steps_since_warm - self._shadow_lead  # frames after frame 0 fed so far
        frames = self._history[:, -(fed + 1) :]
        if rows is not None:
            frames = frames[rows]
        if fed == 0:
            origin = frames[:, 0]
            shadow = self.inference.encoders.initial_state(frames.shape[0], frames)
        else:
            shadow, origin = self.inference.encoders.warm(frames)
        if rows is None:
            self._shadow, self._shadow_origin = shadow, origin
            return
        self._shadow = tuple(x.clone() for x in self._shadow)
        self._shadow[0][:, rows], self._shadow[1][:, rows] = shadow
        self._shadow_origin = self._shadow_origin.clone()
        self._shadow_origin[rows] = origin

    def _end_window(self) -> None:
        """Receding window: the LSTMs restart on the history's last 8 frames with a new origin
        (the shadow, fed frame by frame, or the one-shot warm-up)."""
        if self._shadow is not None:
            self.encoder_state, self.origin = self._shadow, self._shadow_origin
            self.steps_since_warm = 0
            self._shadow = self._shadow_origin = None
        else:
            self._warm(self._history)

    @torch.no_grad()
    def reset(self, state: CrowdState, env_mask: Tensor | None = None) -> None:
        """Warm up on a straight-line history at each agent's start velocity: every agent's, or
        only the agents of the environments in ``env_mask`` ``[B]`` (a vector env's autoreset),
        the others keeping their LSTM state and history."""
        position = state.position.reshape(-1, 2)
        velocity = state.velocity.reshape(-1, 2)
        a = position.shape[0]
        every = env_mask is None or bool(env_mask.all())  # all restart: the full warm-up
        if every or self._history is None or self._history.shape[0] != a:
            self._history = straight_history(
                position, velocity, self.config.obs_len, self.config.dt
            )
            self._warm(self._history)
            self._fresh = True  # the current state is the history's last frame, already fed
            return
        rows = env_mask.to(torch.bool).repeat_interleave(state.n_agents)
        if not bool(rows.any()):
            return
        fresh = straight_history(
            position[rows], velocity[rows], self.config.obs_len, self.config.dt
        )
        (h, c), origin = self.inference.encoders.warm(fresh)
        history, self.origin = self._history.clone(), self.origin.clone()
        history[rows], self.origin[rows] = fresh, origin
        self._history = history
        self.encoder_state = tuple(x.clone() for x in self.encoder_state)
        self.encoder_state[0][:, rows], self.encoder_state[1][:, rows] = h, c
        # Only these rows' current state is their history's last frame, already fed (True:
        # every row's, still). The receding-window re-warm stays on the batch's one schedule.
        if self._fresh is not True:
            self._fresh = rows if self._fresh is False else self._fresh | rows

    @torch.no_grad()
    def warm_start(self, histories: Tensor, state: CrowdState) -> None:
        """Zero the LSTMs and warm them up on real histories ``[B * N, L >= 8, 2]`` (absolute
        px, frames dt apart) ending at ``state``.

        The last 8 frames are used: frames 1..7 are fed (frame 0 has no velocity) and frame 0
        becomes the origin, exactly as `nsp_env.models.window_rollout.rollout_windows` does on a
        dataset window.
        """
        a, obs = state.n_envs * state.n_agents, self.config.obs_len
        h = histories.to(state.position).reshape(a, -1, 2)
        if h.shape[1] < obs:
            raise ValueError(
                f"NSP warms its LSTMs up on {obs} observed frames; the histories have "
                f"{h.shape[1]} (give at least {obs} frames per agent, 0.4 s apart)"
            )
        self._history = h[:, -obs:].clone()
        self._warm(self._history)
        self._fresh = True  # the last frame is the current state, already fed

    @torch.no_grad()
    def enter(self, agents: Tensor, histories: Tensor, state: CrowdState) -> None:
        """Warm the LSTMs of ``agents`` (``[B, N]`` bool) up on ``histories`` ``[B, N, L, 2]``
        (absolute px, L >= 9, ending at their current position) as they enter mid-episode; the
        other agents keep their encoder state.

        Unless the current state is already fed (right after a reset), the next `parameters`
        call appends the current position, so the entrants warm up on the 8 frames before it.
        """
        if self._history is None or self._history.shape[0] != state.n_envs * state.n_agents:
            self.reset(state)
        obs = self.config.obs_len
        rows = agents.reshape(-1).nonzero().squeeze(-1)
        if len(rows) == 0:
            return
        h = histories.to(state.position).reshape(-1, histories.shape[-2], 2)[rows]
        if h.shape[1] < obs + 1:
            raise ValueError(f"entering agents need {obs + 1} history frames, got {h.shape[1]}")
        h = h[:, -obs:] if self._fresh else h[:, -obs - 1 : -1]
        (hs, cs), origin = self.inference.encoders.warm(h)
        (h_all, c_all) = self.encoder_state
        h_all, c_all, o_all = h_all.clone(), c_all.clone(), self.origin.clone()
        h_all[:, rows], c_all[:, rows], o_all[rows] = hs, cs, origin
        self.encoder_state, self.origin = (h_all, c_all), o_all
        history = self._history.clone()
        history[rows] = h
        self._history = history
        self._resync_shadow(agents.reshape(-1))

    # -- parameters ------------------------------------------------------------------------
    @torch.no_grad()
    def parameters(self, state: CrowdState, pairs: NeighbourPairs) -> ForceParameters:
        """tau for every agent and k_nj for every pair, from the current state."""
        if self._history is None or self._history.shape[0] != state.n_envs * state.n_agents:
            self.reset(state)
        position = state.position.reshape(-1, 2)
        velocity = state.velocity.reshape(-1, 2)
        fresh, self._fresh = self._fresh, False
        if isinstance(fresh, Tensor):  # some environments restarted: they skip one frame
            stale = ~fresh
            moved = torch.cat([self._history[:, 1:], position[:, None]], 1)
            self._history = torch.where(stale[:, None, None], moved, self._history)
            self.steps_since_warm += 1
            if self.incremental_warm and self.steps_since_warm >= self._shadow_lead:
                self._feed_shadow(stale)
                # The restarted rows skipped this frame: their shadow restarts from their new
                # history, one frame longer, so that it still ends the window on 8 frames.
                self._resync_shadow(fresh)
            if self.steps_since_warm >= self.window:
                self._end_window()
            else:
                local = position - self.origin
                h, c = self.inference.encoders.step(local, velocity, self.encoder_state)
                old_h, old_c = self.encoder_state
                keep = fresh[None, :, None]
                self.encoder_state = torch.where(keep, old_h, h), torch.where(keep, old_c, c)
        elif not fresh:
            self._history = torch.cat([self._history[:, 1:], position[:, None]], 1)
            self.steps_since_warm += 1
            if self.incremental_warm and self.steps_since_warm >= self._shadow_lead:
                self._feed_shadow()
            if self.steps_since_warm >= self.window:
                self._end_window()
            else:
                local = position - self.origin
                self.encoder_state = self.inference.encoders.step(
                    local, velocity, self.encoder_state
                )
        goal_code, collision_code = self.inference.encoders.codes(self.encoder_state)
        goal = state.goal.reshape(-1, 2) - self.origin
        tau = self.inference.tau(goal_code, goal).view(state.n_envs, state.n_agents)
        agent, other = pairs.flat_agent_index, pairs.flat_other_index
        neighbour_state = torch.cat([position[other] - self.origin[agent], velocity[other]], -1)
        k = self.inference.k(collision_code, agent, neighbour_state)
        return ForceParameters(tau=tau, k_pair=k, k_env=self.model.k_env.detach())
