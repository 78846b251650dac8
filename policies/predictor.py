"""`PredictorPolicy`: any trajectory predictor as a closed-loop (receding-horizon) policy.

A predictor is a callable from observed histories to futures::

    predictor(history)                 # history [M, 8, 2] -> future [M, 12, 2]
    predictor(history, context=ctx)    # the same, also given a `PredictionContext`
                                       # (scene, goals, env / slot of each row, everyone's history)

It may return ``[M, K, 12, 2]`` samples instead (one is picked per agent: at random from the
environment's generator, the first, or their mean), a torch tensor or a numpy array, and any
horizon H >= ``replan_every``. Positions are absolute, in the scene's pixels (``units="px"``) or
metres (``units="m"``), one frame per ``dt`` = 0.4 s. The adapter passes ``context=`` only when
the callable has a parameter named ``context`` (or ``**kwargs``).

Every ``replan_every`` steps (1: every step) the policy asks the predictor for all of its agents at
once (one batched call, rows of all environments stacked) and then steers each agent to the plan's
next position: a = ((p_target - p) / dt - v) / dt, the acceleration that makes the semi-implicit
Euler step land on the target, norm-clipped to ``max_acceleration`` (the simulator's action bound
by default). Histories come from a per-slot buffer of the last 8 positions; an agent that starts
without them gets a straight line at its start velocity (as NSP's warm-up).

Wrapping your own model takes a few lines (docs/policies.md has Y-net / Trajectron++ sketches)::

    def my_predictor(history):                      # [M, 8, 2] px
        with torch.no_grad():
            return my_net(history - history[:, -1:]) + history[:, -1:]   # [M, 12, 2] px

    policy = PredictorPolicy(my_predictor, replan_every=1)
"""

from __future__ import annotations

import dataclasses
import inspect
import os
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import Tensor

from nsp_env.env.simulator import CrowdSimulator
from nsp_env.errors import ConfigError
from nsp_env.scenes.scene import Scene
from policies.base import HistoryBuffer, clip_norm, reach_acceleration

SAMPLE_MODES = ("random", "first", "mean")


@dataclasses.dataclass(frozen=True)
class PredictionContext:
    """What a predictor may use besides the histories (rows = the ``M`` agents being predicted).

    Attributes:
        scene: the `Scene` (label map, obstacle mask, ``metres_per_pixel``, background image).
        env_index: ``[M]`` environment of each row; ``agent_index``: ``[M]`` its slot.
        goal: ``[M, 2]`` each agent's goal, in ``units``.
        time_left: ``[M]`` seconds to each agent's deadline.
        histories: ``[B, N, 8, 2]`` every slot's history (neighbours for social models), ``units``.
        alive: ``[B, N]`` which slots hold agents.
        dt: seconds between frames; units: "px" or "m"; metres_per_pixel: the scene's scale.
    """

    scene: Scene
    env_index: Tensor
    agent_index: Tensor
    goal: Tensor
    time_left: Tensor
    histories: Tensor
    alive: Tensor
    dt: float
    units: str
    metres_per_pixel: float


def _accepts_context(fn: Callable) -> bool:
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(p.name == "context" or p.kind is inspect.Parameter.VAR_KEYWORD for p in params)


def constant_velocity_predictor(history: Tensor, horizon: int = 12) -> Tensor:
    """``[M, horizon, 2]``: the last observed displacement repeated (the CV baseline)."""
    last, step = history[:, -1:], history[:, -1:] - history[:, -2:-1]
    k = torch.arange(1, horizon + 1, dtype=history.dtype, device=history.device).view(1, -1, 1)
    return last + step * k


class PredictorPolicy:
    """Closed-loop policy around a trajectory predictor (see the module docstring).

    Args:
        predictor: ``history [M, 8, 2] (, context=...) -> [M, H, 2] or [M, K, H, 2]``.
        replan_every: m, steps between predictions (1..H); in between the agent follows its plan.
        sample: how to choose among K samples: "random" (environment generator), "first", "mean".
        units: "px" (scene pixels) or "m" (metres) for the predictor's inputs and outputs.
        max_acceleration: bound on |a|, px/s^2; None: the simulator's action bound
            (``CrowdConfig.max_acceleration_mps2``); ``float("inf")``: unbounded.
        obs_len: observed frames the predictor takes (8).
    """

    def __init__(
        self,
        predictor: Callable[..., Any],
        replan_every: int = 1,
        sample: str = "random",
        units: str = "px",
        max_acceleration: float | None = None,
        obs_len: int = 8,
    ):
        if not callable(predictor):
            raise TypeError(f"predictor must be callable, got {type(predictor).__name__}")
        if replan_every < 1:
            raise ConfigError(f"replan_every must be at least 1, got {replan_every}")
        if sample not in SAMPLE_MODES:
            raise ConfigError(f"sample must be one of {SAMPLE_MODES}, got {sample!r}")
        if units not in ("px", "m"):
            raise ConfigError(f"units must be 'px' or 'm', got {units!r}")
        self.predictor = predictor
        self.replan_every = int(replan_every)
        self.sample = sample
        self.units = units
        self.max_acceleration = max_acceleration
        self.history = HistoryBuffer(obs_len)
        self._with_context = _accepts_context(predictor)
        self.card: dict = {}  #: model card of a shipped predictor (`lstm_predictor_policy`)
        self.generator: torch.Generator | None = None
        self.plan: Tensor | None = None  #: [B, N, H, 2] px, absolute
        self.age: Tensor | None = None  #: [B, N] steps since each slot's plan was made
        self._step = 0

    # -- episode -----------------------------------------------------------------------------
    def reset(self, sim: CrowdSimulator, agents: Tensor, generator: torch.Generator) -> None:
        self.generator = generator
        self.history.reset(sim, agents)
        if sim.step_count == 0:
            self.age, self.plan = None, None  # a new episode: forget every plan
        self._age_to(sim)
        self.age = torch.where(agents, torch.full_like(self.age, 1 << 30), self.age)

    def warm_start(self, sim: CrowdSimulator, histories: Tensor) -> None:
        """Start every slot from real histories ``[B, N, L >= 8, 2]`` ending now (px)."""
        if self.generator is None:
            self.generator = sim.generator
        self.history.warm_start(sim, histories.to(sim.device))
        self._age_to(sim)
        self.age.fill_(1 << 30)

    def _age_to(self, sim: CrowdSimulator) -> None:
        shape = (sim.n_envs, sim.n_agents)
        stale = self._step > sim.step_count or (sim.step_count == 0 and self._step != 0)
        if self.age is None or self.age.shape != shape or stale:
            self.age = torch.full(shape, 1 << 30, dtype=torch.int64, device=sim.device)
            self.plan = None
        else:
            self.age = self.age + (sim.step_count - self._step)
        self._step = sim.step_count

    # -- acting ------------------------------------------------------------------------------
    def act(self, sim: CrowdSimulator, agents: Tensor) -> Tensor:
        state = sim.state
        if self.age is None:
            raise RuntimeError("reset the policy (sim.reset or policy.reset) before acting")
        histories = self.history.sync(sim)
        self._age_to(sim)
        horizon = None if self.plan is None else self.plan.shape[2]
        due = self.age >= self.replan_every
        if horizon is not None:
            due |= self.age >= horizon
        due &= agents & state.alive
        if bool(due.any()):
            self._replan(sim, due, histories)
        if self.plan is None:
            return torch.zeros_like(state.velocity)
        mine = agents & state.alive & (self.age < self.plan.shape[2])
        index = self.age.clamp(0, self.plan.shape[2] - 1)
        target = torch.gather(self.plan, 2, index[..., None, None].expand(-1, -1, 1, 2))[:, :, 0]
        accel = reach_acceleration(state.position, state.velocity, target, sim.config.dt)
        bound = sim.max_acceleration_px if self.max_acceleration is None else self.max_acceleration
        accel = clip_norm(accel, bound)
        return torch.where(mine[..., None], accel, 0.0)

    def _replan(self, sim: CrowdSimulator, due: Tensor, histories: Tensor) -> None:
        state = sim.state
        env, slot = due.nonzero(as_tuple=True)
        scale = sim.metres_per_pixel if self.units == "m" else 1.0
        rows = histories[env, slot] * scale
        context = None
        if self._with_context:
            context = PredictionContext(
                scene=sim.scene,
                env_index=env,
                agent_index=slot,
                goal=state.goal[env, slot] * scale,
                time_left=state.time_left[env, slot],
                histories=histories * scale,
                alive=state.alive,
                dt=sim.config.dt,
                units=self.units,
                metres_per_pixel=sim.metres_per_pixel,
            )
        future = self.predict(rows, context) / scale
        if self.plan is None or self.plan.shape[2] != future.shape[1]:
            if self.plan is not None:
                raise ConfigError(
                    f"the predictor's horizon changed from {self.plan.shape[2]} to "
                    f"{future.shape[1]} frames"
                )
            b, n = due.shape
            self.plan = state.position.new_zeros(b, n, future.shape[1], 2)
        self.plan[env, slot] = future.to(self.plan)
        self.age[env, slot] = 0

    @property
    def takes_context(self) -> bool:
        """Whether the predictor accepts ``context=`` (a `PredictionContext`)."""
        return self._with_context

    def predict(self, rows: Tensor, context: PredictionContext | None = None) -> Tensor:
        """One future per row, ``[M, H, 2]``, from histories ``rows`` ``[M, L, 2]`` in the
        policy's units: the predictor's output, or one of its K samples as ``sample`` says
        (random draws from ``generator``). ``context`` goes to a predictor that `takes_context`.
        """
        out = self.predictor(rows, context=context) if self._with_context else self.predictor(rows)
        return self._one_future(out, rows.shape[0])

    def _one_future(self, out: Any, m: int) -> Tensor:
        if isinstance(out, np.ndarray):
            out = torch.from_numpy(out)
        if not isinstance(out, Tensor):
            raise TypeError(f"the predictor returned {type(out).__name__}, not a tensor / array")
        out = out.detach().to(torch.float32)
        if out.ndim == 4:
            if out.shape[0] != m or out.shape[-1] != 2:
                raise ConfigError(f"samples must be [M={m}, K, H, 2], got {list(out.shape)}")
            k = out.shape[1]
            if self.sample == "mean":
                out = out.mean(1)
            elif self.sample == "first" or k == 1:
                out = out[:, 0]
            else:
                pick = torch.randint(k, (m,), generator=self.generator, device=out.device)
                out = out[torch.arange(m, device=out.device), pick]
        if out.ndim != 3 or out.shape[0] != m or out.shape[-1] != 2:
            raise ConfigError(
                f"the predictor must return [M={m}, H, 2] futures or [M, K, H, 2] samples, "
                f"got {list(out.shape)}"
            )
        if out.shape[1] < self.replan_every:
            raise ConfigError(
                f"the predictor's horizon ({out.shape[1]} frames) is shorter than "
                f"replan_every={self.replan_every}"
            )
        if not bool(torch.isfinite(out).all()):
            raise ConfigError("the predictor returned NaN or infinite positions")
        return out


def lstm_predictor_policy(
    checkpoint: str | os.PathLike = "lstm_predictor", **kwargs: Any
) -> PredictorPolicy:
    """The project's black-box LSTM predictor (`nsp_env.models.deep_predictor`) as a policy.

    ``kwargs`` go to `PredictorPolicy` (``replan_every``, ``max_acceleration``). The shipped
    checkpoint works in SDD pixels, so use it on SDD-scale scenes (built-ins, ``sdd/*``).
    """
    from nsp_env.models.deep_predictor import load_lstm_predictor

    model, card = load_lstm_predictor(checkpoint)
    kwargs.setdefault("units", "px" if model.config.units == "px" else "m")
    policy = PredictorPolicy(model.predict, obs_len=model.config.obs_len, **kwargs)
    policy.card = card
    return policy
