"""The batched crowd: B environments x N agents stepped as tensors, no dicts.

`CrowdSimulator` owns the scene's physics tables, the crowd model that gives tau, k_nj and k_env,
the pymunk contact layer and one seeded ``torch.Generator``. The PettingZoo env is a thin edge over
it; experiments and policies use it directly. Units: pixels and seconds inside (as NSP is trained),
metres in observations and rewards.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from nsp_env.env.checks import (
    as_coordinates,
    check_count,
    check_inside,
    check_seed,
    check_speeds,
)
from nsp_env.env.config import CrowdConfig
from nsp_env.env.driver import (
    Policy,
    SupportsAlpha,
    SupportsWarmStart,
    WarmStartSource,
    force_model_source,
)
from nsp_env.env.observation import RayCaster, build_observations, observation_size
from nsp_env.env.spawning import SpawnSampler
from nsp_env.env.threads import pinned_when_deterministic
from nsp_env.errors import ConfigError
from nsp_env.physics.config import ForceConfig, force_config_for
from nsp_env.physics.contacts import ContactDetector, ContactLedger, ContactMode
from nsp_env.physics.environment import ObstacleField
from nsp_env.physics.integrator import check_stable_time_step
from nsp_env.physics.parameters import SOCIAL_FORCE_PRESETS, ParameterSource
from nsp_env.physics.state import CrowdState
from nsp_env.physics.step import Forces, StepResult, step
from nsp_env.physics.walls import WallConstraint
from nsp_env.routes.planner import RoutePlanner
from nsp_env.routes.stuck import StuckDetector
from nsp_env.scenes.scene import Scene
from nsp_env.task import navigation_reward, reached_goal


def limit_speed(
    velocity: Tensor, control: Tensor, dt: float, max_speed_px: float, agents: Tensor
) -> tuple[Tensor, Tensor]:
    """Reduce the accelerations of ``agents`` so that |v + dt a| <= ``max_speed_px``.

    ``velocity`` and ``control`` are ``[B, N, 2]`` (px/s, px/s^2), ``agents`` ``[B, N]`` bool.
    An acceleration that would overshoot is replaced by the one reaching exactly the limit along
    the same new velocity direction. Returns the accelerations and ``[B, N]`` bool, limited.
    """
    v_new = velocity + dt * control
    speed = torch.linalg.vector_norm(v_new, dim=-1)
    over = (speed > max_speed_px) & agents
    if not bool(over.any()):
        return control, over
    scale = (max_speed_px / speed.clamp_min(max_speed_px)).unsqueeze(-1)
    limited = torch.where(over.unsqueeze(-1), (v_new * scale - velocity) / dt, control)
    return limited, over


@dataclasses.dataclass(frozen=True)
class StepOutcome:
    """What one batched step produced, beyond the new state.

    Attributes:
        reward: ``[B, N]`` per-agent reward (zero for agents that were not alive).
        arrived: ``[B, N]`` bool, reached the goal this step.
        terminated: ``[B, N]`` bool, left the episode this step (arrived with on_goal="leave").
        truncated: ``[B]`` bool, the environment hit its step limit.
        colliding: ``[B, N]`` bool, the agent's disc overlaps another's after this step.
        contacts: ``[P, 3]`` int64 (b, i, j) overlapping pairs after this step.
        forces: the three forces that acted during the step, px/s^2.
        physics: the raw physics step (neighbour pairs, tau / k, applied acceleration).
        stuck: ``[B, N]`` bool, agents found stuck this step (alive, not arrived, displaced
            under ``StuckConfig.min_displacement_m`` over its window); background ones were
            given a new goal when ``StuckConfig.replan`` is "goal".
    """

    reward: Tensor
    arrived: Tensor
    terminated: Tensor
    truncated: Tensor
    colliding: Tensor
    contacts: Tensor
    forces: Forces
    physics: StepResult
    stuck: Tensor | None = None


class RouteWarning(UserWarning):
    """A given goal was not reachable and was moved to the nearest reachable point."""


def expand_histories(
    histories: Tensor | np.ndarray,
    n_envs: int,
    n_agents: int,
    device: torch.device | str | None = None,
) -> Tensor:
    """``[B, N, L, 2]`` float32 observed positions from ``[B, N, L, 2]``, ``[N, L, 2]`` (shared
    by every environment) or ``[B N, L, 2]``."""
    h = torch.as_tensor(np.asarray(histories), dtype=torch.float32, device=device)
    if h.ndim == 3 and h.shape[0] == n_agents:
        h = h.expand(n_envs, *h.shape).clone()
    elif h.ndim == 3 and h.shape[0] == n_envs * n_agents:
        h = h.reshape(n_envs, n_agents, *h.shape[1:])
    if h.ndim != 4 or h.shape[:2] != (n_envs, n_agents) or h.shape[-1] != 2:
        raise ConfigError(
            f"histories_px must have shape [N, L, 2] = [{n_agents}, L, 2] or [B, N, L, 2] = "
            f"[{n_envs}, {n_agents}, L, 2], got {list(h.shape)}"
        )
    return h


class CrowdSimulator:
    """B copies of a scene, N pedestrian slots each, under NSP-SFM forces.

    Args:
        scene: the scene every environment uses.
        config: episode configuration (agents, limits, spawning, observations, rewards).
        n_envs: B, environments stepped together.
        crowd_model: gives tau, k_nj and k_env; the hand-tuned social force (tau 0.5 s,
            k_nj 25, k_env 65) when None.
        force_config: hyperparameters of the forces; the scene's column of spec table 9.6 when None.
        device: torch device of all tensors.
        background_policy: optional `nsp_env.env.driver.Policy` that drives the background agents
            (those ``step`` is not given a ``control`` for). A policy with a ``parameter_source``
            (`policies.base.ForceModelPolicy`: social force, NSP) is the fast path: its source
            becomes ``crowd_model`` and the forces are computed once per step, inside the
            physics step (its ``act`` is not called). Any other policy is reset with the
            episode and asked for ``act(sim, background)`` every step. A policy with an
            ``alpha(sim)`` method (NSP's CVAE) adds that stochastic position term to its agents.
            None: the background follows ``crowd_model``'s forces (the default behaviour).
        agent_radius_px: disc radii, px: a scalar, ``[N]`` (per slot, shared by all
            environments) or ``[B, N]``; None: everyone has the crowd's radius
            (``CrowdConfig.agent_radius_m``, else the scene's ``agent_radius_px``). The radii
            are used for contacts (r_i + r_j), solid walls (each disc keeps its own radius
            from obstacles), spawn separation and rendering; the forces do not use them.

    Attributes:
        radii_px: ``[B, N]`` float32 tensor, every agent's disc radius, px.
        radius_px: a float: the common radius when all are equal, else the crowd's default
            radius (the scene's / ``CrowdConfig.agent_radius_m``); code that must handle
            mixed radii reads ``radii_px``.
        uniform_radius: all agents have the same radius.
        crowd_radius_px: the crowd's default radius (``CrowdConfig.agent_radius_m``, else the
            scene's), px, whatever ``agent_radius_px`` says.
    """

    def __init__(
        self,
        scene: Scene,
        config: CrowdConfig | None = None,
        n_envs: int = 1,
        crowd_model: ParameterSource | None = None,
        force_config: ForceConfig | None = None,
        device: str | torch.device = "cpu",
        background_policy: Policy | None = None,
        agent_radius_px: float | Tensor | np.ndarray | None = None,
    ):
        self.scene = scene
        self.config = config or CrowdConfig()
        self.n_envs = check_count(n_envs, "n_envs")
        self.n_agents = self.config.n_agents
        self.device = torch.device(device)
        mpp = scene.metres_per_pixel
        self.metres_per_pixel = mpp
        cap = self.config.max_desired_speed_mps
        self.force_config = force_config or force_config_for(
            scene.hyperparameter_set,
            dt=self.config.dt,
            max_desired_speed=None if cap is None else cap / mpp,
        )
        if abs(self.force_config.dt - self.config.dt) > 1e-12:
            raise ConfigError(
                f"force_config.dt = {self.force_config.dt} s differs from config.dt = "
                f"{self.config.dt} s; set both to the same time step"
            )
        if background_policy is not None and not isinstance(background_policy, Policy):
            raise TypeError(
                f"background_policy must be a policy with reset(sim, agents, generator) and "
                f"act(sim, agents) (nsp_env.env.driver.Policy), got "
                f"{type(background_policy).__name__}; "
                "pass a ParameterSource as crowd_model instead"
            )
        self.background_policy = background_policy
        source = force_model_source(background_policy)
        self._background_fast = source is not None
        # Checked once: an isinstance against a runtime protocol costs microseconds per step.
        self._background_alpha = isinstance(background_policy, SupportsAlpha)
        if source is not None:
            if crowd_model is not None and crowd_model is not source:
                raise ConfigError(
                    "background_policy is a force-model policy whose parameter source becomes "
                    "the crowd model; do not also pass a different crowd_model"
                )
            crowd_model = source
        self.crowd_model = crowd_model or SOCIAL_FORCE_PRESETS["sf25"]
        check_stable_time_step(self.config.dt, self.crowd_model)
        self.crowd_radius_px = float(
            scene.agent_radius_px
            if self.config.agent_radius_m is None
            else self.config.agent_radius_m / mpp
        )
        self._set_radii(agent_radius_px)
        self.goal_radius_px = self.config.goal_radius_m / mpp
        self.field = ObstacleField.from_scene(scene, self.device)
        routes = self.config.routes
        # Routes are planned for the widest disc: a gap it passes every disc passes.
        self.routes = (
            RoutePlanner(scene, float(self.radii_px.max()), routes, self.device)
            if routes.mode == "geodesic"
            else None
        )
        # Goal line-of-sight clearance: the crowd's radius (a preference, not a constraint).
        self.spawner = SpawnSampler(
            scene,
            self.device,
            clearance_px=self.crowd_radius_px,
            reachable_px=None if self.routes is None else self.routes.grid.reachable_px,
        )
        stuck = self.config.stuck
        self.stuck_detector = StuckDetector(
            max(1, round(stuck.window_s / self.config.dt)), stuck.min_displacement_m / mpp
        )
        self._route_slot: Tensor | None = None
        #: ``[B]`` stuck-pedestrian onsets (an agent flagged after a step it was not) since reset.
        self.stuck_total = torch.zeros(self.n_envs, dtype=torch.int64, device=self.device)
        self.walls = (
            WallConstraint(scene.obstacle_mask, self.device)
            if self.config.walls == "solid"
            else None
        )
        obs_cfg = self.config.observation
        self.rays = RayCaster(
            torch.from_numpy(scene.obstacle_mask).to(self.device),
            obs_cfg.n_rays,
            obs_cfg.ray_range_m / mpp,
        )
        self.contact_mode = ContactMode(self.config.contact_mode)
        self.contacts = ContactDetector(
            self.n_envs,
            self.n_agents,
            self.radius_px if self.uniform_radius else self._radii64,
            self.contact_mode,
        )
        self.ledger = ContactLedger(self.n_envs, self.n_agents)
        #: optional ``[B, N]`` bool: agents the crowd's forces see; None = everyone. An agent
        #: not visible (an invisible robot) is nobody's neighbour in F_col / NSP, but still
        #: collides (contacts) and observes.
        self.visible: Tensor | None = None
        self.generator = torch.Generator(self.device)
        self._seeded = False
        self.state: CrowdState | None = None
        self.step_count = 0
        self.last_forces: Forces | None = None
        self._last_colliding: Tensor | None = None

    def _set_radii(self, radius_px: float | Tensor | np.ndarray | None) -> None:
        """Validate ``agent_radius_px`` and set ``radii_px``, ``radius_px``, ``uniform_radius``."""
        b, n = self.n_envs, self.n_agents
        if radius_px is None:
            radius_px = self.crowd_radius_px
        if isinstance(radius_px, Tensor):
            r = radius_px.detach().to("cpu", torch.float64)
        else:
            try:
                r = torch.from_numpy(np.array(radius_px, dtype=np.float64))
            except (TypeError, ValueError):
                raise TypeError(
                    f"agent_radius_px must be a number or an array of numbers, got {radius_px!r}"
                ) from None
        if r.dim() == 0 or r.shape == (n,) or r.shape == (b, n):
            r = r.broadcast_to(b, n).contiguous()
        else:
            raise ConfigError(
                f"agent_radius_px must be a scalar, [N] = [{n}] or [B, N] = [{b}, {n}], "
                f"got {list(r.shape)}"
            )
        if not (bool(torch.isfinite(r).all()) and bool((r > 0).all())):
            raise ConfigError("agent_radius_px must be finite and > 0")
        self._radii64 = r  # float64 CPU, for the contact detector's exact test
        self.radii_px = r.to(self.device, torch.float32)
        first = float(r.reshape(-1)[0]) if r.numel() else self.crowd_radius_px
        self.uniform_radius = bool((r == first).all())
        self.radius_px = first if self.uniform_radius else self.crowd_radius_px

    # -- properties ------------------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        """Length of one agent's observation vector."""
        return observation_size(self.config.observation)

    @property
    def max_acceleration_px(self) -> float:
        """Action bound, px/s^2."""
        return self.config.max_acceleration_mps2 / self.metres_per_pixel

    @property
    def _wall_radius(self) -> float | Tensor:
        return self.radius_px if self.uniform_radius else self.radii_px

    def _require_state(self) -> CrowdState:
        if self.state is None:
            raise RuntimeError("call reset() before stepping or observing the crowd")
        return self.state

    # -- episode ---------------------------------------------------------------------------
    def seed(self, seed: int | None) -> None:
        """Seed the simulator's generator (0 <= seed < 2**64); None draws fresh entropy."""
        seed = check_seed(seed)
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1, dtype=np.uint64)[0] >> 1)
        self.generator.manual_seed(int(seed))
        self._seeded = True

    @pinned_when_deterministic
    def reset(
        self,
        seed: int | None = None,
        positions_px: Tensor | np.ndarray | None = None,
        goals_px: Tensor | np.ndarray | None = None,
        velocities_px: Tensor | np.ndarray | None = None,
        histories_px: Tensor | np.ndarray | None = None,
    ) -> CrowdState:
        """Start new episodes in all environments.

        Args:
            seed: seeds the generator; None continues its stream (fresh entropy on first use).
            positions_px: optional ``[B, N, 2]`` (or ``[N, 2]``, shared) start positions, px.
            goals_px: optional goals of the same shape, px.
            velocities_px: optional start velocities of the same shape, px/s (e.g. observed
                ones, `nsp_env.goals.sampler.start_from_windows`); else a sampled speed
                towards the goal. The arrival deadline follows from either speed.
            histories_px: optional observed past ``[B, N, L, 2]`` (or ``[N, L, 2]``), px, L >= 2
                frames ``config.dt`` apart, ending at the start (e.g. a dataset window's 8
                observed frames): each agent starts at its last frame with the last finite
                difference as velocity, and the crowd model and the background policy warm up
                on the frames (NSP's LSTMs on the last 8) instead of on a straight line at the
                start velocity. Replaces ``positions_px`` and ``velocities_px``.
        """
        history = self._given_histories(histories_px)
        if history is not None:
            if positions_px is not None or velocities_px is not None:
                raise ConfigError(
                    "histories_px sets the start positions and velocities (its last frame and "
                    "last finite difference); do not also give positions_px or velocities_px"
                )
            positions_px = history[..., -1, :]
            velocities_px = (history[..., -1, :] - history[..., -2, :]) / self.config.dt
        if seed is not None or not self._seeded:
            self.seed(seed)
        b, n, g = self.n_envs, self.n_agents, self.generator
        spawn = self.config.spawn
        position = self._given(positions_px, "positions_px")
        if position is None:
            separation = spawn.separation_radii * (
                self.radius_px if self.uniform_radius else self.radii_px
            )
            position = self.spawner.positions(b, n, separation, g)
        goal = self._given(goals_px, "goals_px")
        if goal is not None and self.routes is not None:
            goal = self._reachable_goals(goal)
        if goal is None:
            goal = self.spawner.goals(
                position,
                spawn.min_goal_distance_fraction * self.spawner.diagonal_px,
                spawn.candidates,
                g,
            )
        if self.routes is not None:
            self._route_slot = self.routes.assign(goal)
        velocity, time_left = self._start_motion(
            position, goal, self._given(velocities_px, "velocities_px")
        )
        alive = torch.ones(b, n, dtype=torch.bool, device=self.device)
        self.stuck_detector.reset(position)
        self.stuck_total.zero_()
        self._stuck_before = torch.zeros_like(alive)
        self.state = CrowdState(position, velocity, goal, time_left, alive)
        self.step_count = 0
        self.last_forces = None
        self._last_colliding = None
        self.ledger.reset()
        if not self._background_fast:  # a force-model background policy resets its own source
            self.crowd_model.reset(self.state)
        if self.background_policy is not None:
            self.background_policy.reset(self, alive.clone(), self.generator)
        if history is not None:
            self.warm_start(history)
        return self.state

    @pinned_when_deterministic
    def reset_envs(
        self, env_mask: Tensor, generators: Sequence[torch.Generator] | None = None
    ) -> CrowdState:
        """Start new episodes in the environments of ``env_mask`` (``[B]`` bool) only.

        The other environments keep their state, crowd-model memory and contact ledger; a
        vector env resets finished episodes this way while the rest run on. The reset
        environments get fresh starts, goals and start velocities as `reset` draws them, from
        ``generators[b]`` for environment b when given (per-environment seeds), else from the
        simulator's generator.
        """
        state = self._require_state()
        mask = torch.as_tensor(env_mask, dtype=torch.bool, device=self.device)
        if mask.shape != (self.n_envs,):
            raise ConfigError(
                f"env_mask must be [B] = [{self.n_envs}] bool, got {list(mask.shape)}"
            )
        if generators is not None and len(generators) != self.n_envs:
            raise ConfigError(
                f"give one generator per environment ({self.n_envs}), got {len(generators)}"
            )
        envs = mask.nonzero().squeeze(-1)
        if len(envs) == 0:
            return state
        draws = (
            [self._spawn(envs, self.generator)]
            if generators is None
            else [self._spawn(e.reshape(1), generators[int(e)]) for e in envs]
        )
        position, goal, velocity, time_left, slot = (
            None if part[0] is None else torch.cat(part) for part in zip(*draws, strict=True)
        )
        fields = {
            "position": state.position.clone(),
            "velocity": state.velocity.clone(),
            "goal": state.goal.clone(),
            "time_left": state.time_left.clone(),
            "alive": state.alive.clone(),
        }
        fields["position"][envs] = position
        fields["velocity"][envs] = velocity
        fields["goal"][envs] = goal
        fields["time_left"][envs] = time_left
        fields["alive"][envs] = True
        self.state = state.replace(**fields)
        if slot is not None:
            route_slot = self._route_slot.clone()
            route_slot[envs] = slot
            self._route_slot = route_slot
        agents = mask[:, None].expand(self.n_envs, self.n_agents)
        self.stuck_detector.restart(agents, self.state.position)
        self.stuck_total[envs] = 0
        self._stuck_before = self._stuck_before & ~agents
        self.ledger.reset(mask)
        if self._last_colliding is not None:
            self._last_colliding = self._last_colliding & ~mask[:, None]
        # The crowd model (a fast-path policy's own source) restarts only these environments.
        self.crowd_model.reset(self.state, mask)
        if self.background_policy is not None and not self._background_fast:
            agents = mask[:, None].expand(self.n_envs, self.n_agents) & self.state.alive
            self.background_policy.reset(self, agents, self.generator)
        return self.state

    def _spawn(self, envs: Tensor, generator: torch.Generator) -> tuple[Tensor, ...]:
        """Starts, goals, start velocities, deadlines and route slots (None without routes)
        for the environments ``envs``."""
        spawn = self.config.spawn
        radius = self.radius_px if self.uniform_radius else self.radii_px[envs]
        position = self.spawner.positions(
            len(envs), self.n_agents, spawn.separation_radii * radius, generator
        )
        goal = self.spawner.goals(
            position,
            spawn.min_goal_distance_fraction * self.spawner.diagonal_px,
            spawn.candidates,
            generator,
        )
        slot = None
        if self.routes is not None:
            keep = None if self._route_slot is None else self._route_slot
            slot = self.routes.assign(goal, keep=keep)
        velocity, time_left = self._start_motion(position, goal, generator=generator, slot=slot)
        return position, goal, velocity, time_left, slot

    @pinned_when_deterministic
    def warm_start(self, histories: Tensor) -> None:
        """Warm the background policy and the crowd model up on observed positions
        ``[B, N, L, 2]`` px ending at the current state (those without a ``warm_start`` keep
        their reset). A force-model background policy warms its own source, which is the
        crowd model."""
        warmed = None
        policy = self.background_policy
        if isinstance(policy, SupportsWarmStart):
            policy.warm_start(self, histories)
            warmed = force_model_source(policy)
        if warmed is not self.crowd_model and isinstance(self.crowd_model, WarmStartSource):
            self.crowd_model.warm_start(histories.reshape(-1, *histories.shape[2:]), self.state)

    def _given_histories(self, value: Tensor | np.ndarray | None) -> Tensor | None:
        if value is None:
            return None
        value = as_coordinates(value, "histories_px", self.device)
        h = expand_histories(value, self.n_envs, self.n_agents, self.device)
        if h.shape[2] < 2:
            raise ConfigError(
                f"histories_px must have shape [N, L, 2] or [B, N, L, 2] with L >= 2 observed "
                f"frames (for a velocity), got {list(h.shape)}"
            )
        if not torch.isfinite(h).all():
            raise ConfigError("histories_px contains NaN or infinite values")
        check_inside(h, "histories_px", self.scene.width, self.scene.height)
        return h

    def _reachable_goals(self, goal: Tensor) -> Tensor:
        """Given goals, unreachable ones moved to the nearest reachable point (with a warning)."""
        snapped = self.routes.snap(goal)
        moved = (snapped != goal).any(-1)
        if bool(moved.any()):
            far = torch.linalg.vector_norm(snapped - goal, dim=-1).max() * self.metres_per_pixel
            warnings.warn(
                f"{int(moved.sum())} of the given goals_px lie outside the reachable part of "
                f"scene {self.scene.name!r} (on or within a disc radius plus "
                f"{self.config.routes.goal_margin_m} m of an obstacle or the border, or cut "
                f"off); moved to the nearest reachable point (at most {float(far):.2f} m); "
                "pass reachable goals (RoutePlanner.snap) or RouteConfig(mode='straight')",
                RouteWarning,
                stacklevel=3,
            )
        return snapped

    def _route_length(self, position: Tensor, goal: Tensor, slot: Tensor | None) -> Tensor:
        """Distance to the goal along the route (straight where there is none), px."""
        straight = torch.linalg.vector_norm(goal - position, dim=-1)
        if self.routes is None or slot is None:
            return straight
        geodesic = self.routes.remaining_px(position, slot)
        return torch.where(torch.isfinite(geodesic), geodesic.clamp_min(straight), straight)

    def _given(self, value: Tensor | np.ndarray | None, name: str) -> Tensor | None:
        if value is None:
            return None
        t = as_coordinates(value, name, self.device)
        if t.shape == (self.n_agents, 2):
            t = t.expand(self.n_envs, -1, -1).clone()
        if t.shape != (self.n_envs, self.n_agents, 2):
            raise ConfigError(
                f"{name} must have shape [N, 2] = [{self.n_agents}, 2] or [B, N, 2] = "
                f"[{self.n_envs}, {self.n_agents}, 2], got {list(t.shape)}"
            )
        if not torch.isfinite(t).all():
            raise ConfigError(f"{name} contains NaN or infinite values")
        if name == "velocities_px":
            check_speeds(t, name, self.metres_per_pixel)
        else:
            check_inside(t, name, self.scene.width, self.scene.height)
        return t

    def _start_motion(
        self,
        position: Tensor,
        goal: Tensor,
        velocity: Tensor | None = None,
        generator: torch.Generator | None = None,
        slot: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Start velocity (``velocity`` if given, else towards the goal at a sampled speed)
        and arrival deadline (the distance at that speed, at least the minimum speed).
        ``slot``: the agents' route fields (default: the whole batch's, `_route_slot`)."""
        spawn, mpp = self.config.spawn, self.metres_per_pixel
        g = self.generator if generator is None else generator
        slot = self._route_slot if slot is None else slot
        shape = position.shape[:-1]
        to_goal = goal - position
        distance = self._route_length(position, goal, slot)
        if velocity is not None:
            speed = torch.linalg.vector_norm(velocity, dim=-1).clamp_min(spawn.min_speed_mps / mpp)
        else:
            speed = spawn.preferred_speed_mps + spawn.speed_std_mps * torch.randn(
                shape, generator=g, device=self.device
            )
            speed = speed.clamp_min(spawn.min_speed_mps) / mpp  # px/s
            if self.routes is not None:  # set off along the route
                ahead = speed * self.config.routes.horizon_s
                aim, _, _ = self.routes.subgoals(position, goal, slot, ahead)
                to_goal = aim - position
            heading = torch.atan2(to_goal[..., 1], to_goal[..., 0])
            heading = heading + spawn.heading_jitter_rad * (
                2 * torch.rand(shape, generator=g, device=self.device) - 1
            )
            velocity = speed.unsqueeze(-1) * torch.stack([heading.cos(), heading.sin()], -1)
        time_left = spawn.deadline_slack * distance / speed
        return velocity, time_left.clamp_min(self.config.dt)

    # -- stepping --------------------------------------------------------------------------
    @pinned_when_deterministic
    def observe(self) -> Tensor:
        """``[B, N, D]`` observations of the current state (layout in `nsp_env.env.observation`)."""
        return build_observations(
            self._require_state(), self.rays, self.metres_per_pixel, self.config.observation
        )

    @pinned_when_deterministic
    def step(
        self,
        control: Tensor | None = None,
        controlled: Tensor | None = None,
        alpha: Tensor | None = None,
    ) -> StepOutcome:
        """Advance every environment by one step of ``dt``.

        Args:
            control: optional ``[B, N, 2]`` accelerations, px/s^2, for the ``controlled`` agents
                (already validated and bounded by the caller).
            controlled: ``[B, N]`` bool; agents not controlled (the background) follow the
                background policy, or the crowd model's forces when there is none.
            alpha: optional ``[B, N, 2]`` stochastic position term, px (the CVAE's sample);
                added to the background policy's own ``alpha``, if any.
        """
        state = self._require_state()
        cfg, mpp = self.config, self.metres_per_pixel
        before = state
        learned = self._following_control(state, control, controlled)
        if self.background_policy is not None:
            control, controlled, alpha = self._background(state, control, controlled, alpha)
        steer = self._steering(state)
        result = step(
            steer,
            self.field,
            self.crowd_model,
            self.force_config,
            control=control,
            controlled=controlled,
            alpha=alpha,
            visible=self.visible,
        )
        new = result.state.replace(goal=state.goal, time_left=state.time_left - cfg.dt)
        if self.walls is not None:
            # Centres that stepped off the map go back onto its edge; two passes of the wall
            # projection (the edge counts as a wall) then settle discs in concave corners, and
            # a last clamp keeps centres on the map where a gap is narrower than a disc.
            alive = new.alive
            position, velocity = self.walls.keep_on_map(new.position, new.velocity, alive)
            position, velocity = self.walls.project(
                position, velocity, self._wall_radius, alive, passes=2
            )
            position, velocity = self.walls.keep_on_map(position, velocity, alive)
            new = new.replace(position=position, velocity=velocity)
        if self.contact_mode is ContactMode.RESOLVE:
            position, velocity, contacts = self.contacts.resolve(
                before.position, new.position, new.velocity, before.alive, cfg.dt
            )
            new = new.replace(position=position, velocity=velocity)
        else:
            contacts = self.contacts.detect(new.position, new.alive)
        self.ledger.record(contacts)
        colliding = torch.zeros_like(new.alive)
        colliding[contacts[:, 0], contacts[:, 1]] = True
        colliding[contacts[:, 0], contacts[:, 2]] = True

        dist_before = torch.linalg.vector_norm(before.goal - before.position, dim=-1)
        dist_after = torch.linalg.vector_norm(new.goal - new.position, dim=-1)
        arrived = before.alive & reached_goal(
            before.position, new.position, before.goal, self.goal_radius_px, cfg.arrival
        )
        reward = navigation_reward(
            (dist_before - dist_after) * mpp, colliding, arrived, before.alive, cfg.reward
        )

        background_rule = cfg.background_on_goal or cfg.on_goal
        if background_rule == cfg.on_goal:  # one rule for every agent
            leaving = arrived if cfg.on_goal == "leave" else torch.zeros_like(arrived)
        else:  # e.g. learned agents leave, the background walks on and keeps the density
            leaving = arrived & (learned if cfg.on_goal == "leave" else ~learned)
        terminated = leaving
        new = new.replace(alive=new.alive & ~leaving)
        new = self._respawn_goals(new, arrived & ~leaving)
        stuck = self.stuck_detector.update(new.position, new.alive & ~arrived)
        # Count onsets: without replanning an agent stays stuck for many steps.
        self.stuck_total += (stuck & ~self._stuck_before).sum(-1)
        self._stuck_before = stuck
        replan_mode = cfg.stuck.replan
        if replan_mode == "auto":
            replan_mode = "goal" if self.routes is not None else "none"
        if replan_mode == "goal":
            replan = stuck & ~self._exposed(state, control, controlled)
            new = self._respawn_goals(new, replan)
        self.state = new
        self.step_count += 1
        self.last_forces = result.forces
        self._last_colliding = colliding
        truncated = torch.full(
            (self.n_envs,), self.step_count >= cfg.max_steps, dtype=torch.bool, device=self.device
        )
        return StepOutcome(
            reward,
            arrived,
            terminated,
            truncated,
            colliding,
            contacts,
            result.forces,
            result,
            stuck,
        )

    def _exposed(self, state: CrowdState, control: Tensor | None, controlled: Tensor | None):
        """``[B, N]`` bool, agents driven by the caller's ``control`` (not replanned)."""
        if control is None:
            return torch.zeros_like(state.alive)
        return state.alive if controlled is None else controlled & state.alive

    def _steering(self, state: CrowdState) -> CrowdState:
        """The state the forces see: with routes, each goal replaced by its sub-goal on the
        route, ``RouteConfig.horizon_s`` ahead at the agent's desired speed (the geodesic
        distance over the time left, capped), and the time left by the time to it."""
        if self.routes is None or self._route_slot is None:
            return state
        dt = self.config.dt
        remaining = self._route_length(state.position, state.goal, self._route_slot)
        speed = remaining / state.time_left.clamp_min(dt)
        cap = self.force_config.max_desired_speed
        if cap is not None:
            speed = speed.clamp_max(cap)
        speed = speed.clamp_min(1e-3)
        lookahead = speed * self.config.routes.horizon_s
        subgoal, path, direct = self.routes.subgoals(
            state.position, state.goal, self._route_slot, lookahead
        )
        time_left = torch.where(direct, state.time_left, path / speed)
        return state.replace(goal=subgoal, time_left=time_left)

    @staticmethod
    def _following_control(
        state: CrowdState, control: Tensor | None, controlled: Tensor | None
    ) -> Tensor:
        """``[B, N]`` bool: the agents that follow the caller's ``control`` this step (the
        learned ones); the others are the background (`CrowdConfig.background_on_goal`)."""
        if control is None:
            return torch.zeros_like(state.alive)
        if controlled is None:
            return torch.ones_like(state.alive)
        return controlled

    def _background(
        self,
        state: CrowdState,
        control: Tensor | None,
        controlled: Tensor | None,
        alpha: Tensor | None,
    ) -> tuple[Tensor | None, Tensor | None, Tensor | None]:
        """Fold the background policy's actions and alpha into the physics step's arguments."""
        policy = self.background_policy
        if control is None:
            exposed = torch.zeros_like(state.alive)
        elif controlled is None:
            exposed = state.alive
        else:
            exposed = controlled & state.alive
        background = state.alive & ~exposed
        if not self._background_fast:
            actions = policy.act(self, background)
            control = (
                actions if control is None else torch.where(exposed[..., None], control, actions)
            )
            controlled = None  # every live agent now follows `control`
        if self._background_alpha:
            extra = policy.alpha(self)
            if extra is not None:
                extra = torch.where(background[..., None], extra, 0.0)
                alpha = extra if alpha is None else alpha + extra
        return control, controlled, alpha

    def _respawn_goals(self, state: CrowdState, agents: Tensor) -> CrowdState:
        """New goal and deadline for ``agents`` ``[B, N]`` bool (on_goal="respawn" arrivals,
        stuck pedestrians replanning); their stuck window starts again."""
        if not bool(agents.any()):
            return state
        spawn = self.config.spawn
        env, agent = agents.nonzero(as_tuple=True)  # only these agents draw new goals
        here = state.position[env, agent]
        goal = self.spawner.goals(
            here,
            spawn.min_goal_distance_fraction * self.spawner.diagonal_px,
            spawn.candidates,
            self.generator,
        )
        slot = None
        if self.routes is not None:
            slot = self.routes.assign(goal, keep=self._route_slot)
            new_slot = self._route_slot.clone()
            new_slot[env, agent] = slot
            self._route_slot = new_slot
        speed_px = spawn.preferred_speed_mps / self.metres_per_pixel
        time_left = spawn.deadline_slack * self._route_length(here, goal, slot) / speed_px
        new_goal, new_time = state.goal.clone(), state.time_left.clone()
        new_goal[env, agent] = goal
        new_time[env, agent] = time_left.clamp_min(self.config.dt)
        self.stuck_detector.restart(agents, state.position)
        return state.replace(goal=new_goal, time_left=new_time)

    @pinned_when_deterministic
    def enter(
        self,
        agents: Tensor,
        positions_px: Tensor,
        velocities_px: Tensor,
        time_left: Tensor,
    ) -> CrowdState:
        """Bring ``agents`` (``[B, N]`` bool, not alive) into the scene now, keeping their goals
        and route fields: at ``positions_px`` ``[B, N, 2]`` with ``velocities_px`` and deadline
        ``time_left`` ``[B, N]`` s (rows of other agents are ignored). Real pedestrians entering a
        replayed scene where and when they did (`nsp_env.experiments.realism`).

        The crowd model (NSP: its LSTMs) and the background policy restart for them on a
        straight-line history at their entry velocity; their stuck window starts now.
        """
        from nsp_env.models.crowd_model import straight_history

        state = self._require_state()
        mask = torch.as_tensor(agents, dtype=torch.bool, device=self.device)
        if mask.shape != (self.n_envs, self.n_agents):
            raise ConfigError(
                f"agents must be [B, N] = [{self.n_envs}, {self.n_agents}] bool, got "
                f"{list(mask.shape)}"
            )
        if bool((mask & state.alive).any()):
            raise ConfigError("enter() is for agents that are not alive; some given ones are")
        m = mask.unsqueeze(-1)
        position = torch.where(m, torch.as_tensor(positions_px).to(state.position), state.position)
        velocity = torch.where(m, torch.as_tensor(velocities_px).to(state.velocity), state.velocity)
        left = torch.where(mask, torch.as_tensor(time_left).to(state.time_left), state.time_left)
        self.state = state.replace(
            position=position, velocity=velocity, time_left=left, alive=state.alive | mask
        )
        self.stuck_detector.restart(mask, position)
        self._stuck_before = self._stuck_before & ~mask
        enter = getattr(self.crowd_model, "enter", None)
        if enter is not None:
            history = straight_history(position, velocity, 9, self.config.dt)
            enter(mask, history, self.state)
        if self.background_policy is not None and not self._background_fast:
            self.background_policy.reset(self, mask, self.generator)
        return self.state

    # -- rendering -------------------------------------------------------------------------
    def render_arrays(self, env_index: int = 0, learned: Tensor | None = None) -> dict:
        """Keyword arguments for `nsp_env.render.render_frame` describing one environment."""
        s = self._require_state()
        arrays = {
            "position": s.position[env_index].numpy(),
            "velocity": s.velocity[env_index].numpy(),
            "goal": s.goal[env_index].numpy(),
            "alive": s.alive[env_index].numpy(),
            "radius_px": self.radii_px[env_index].cpu().numpy(),
            "colliding": self.ledger_step_colliding(env_index),
        }
        if self.last_forces is not None:
            f = self.last_forces
            arrays["forces"] = {
                "goal": f.goal[env_index].numpy(),
                "pedestrian": f.pedestrian[env_index].numpy(),
                "environment": f.environment[env_index].numpy(),
            }
        if learned is not None and not bool(learned.all()):
            arrays["learned"] = learned.numpy()
        return arrays

    def ledger_step_colliding(self, env_index: int = 0) -> np.ndarray:
        """``[N]`` bool, agents in contact after the last step."""
        if self._last_colliding is None:
            return np.zeros(self.n_agents, dtype=bool)
        return self._last_colliding[env_index].numpy()
