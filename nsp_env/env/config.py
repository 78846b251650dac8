"""Configuration of the crowd environment (frozen dataclasses; SI units unless a name says px)."""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from nsp_env.env.checks import check_count
from nsp_env.errors import ConfigError
from nsp_env.routes.config import RouteConfig, StuckConfig


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Per-agent reward terms for RL, summed each step.

    Attributes:
        progress_per_m: reward per metre of reduction in distance to the goal.
        collision: reward (a penalty, so negative) for each step an agent's disc touches another.
        goal: bonus on reaching the goal.
        time_per_step: reward every step (negative: urgency).
        discomfort_distance_m: personal-space distance: a gap (centre distance minus both
            radii) to the nearest other agent below it is penalised, m.
        discomfort_per_m_s: discomfort weight: reward discomfort_per_m_s * (gap -
            discomfort_distance_m) * dt per step inside that distance and not in contact
            (0 = off, the default; the CrowdNav envs apply it to the controlled agent).

    The defaults are the environment's original reward; `RewardConfig.crowdnav` gives the
    social-navigation literature's.
    """

    progress_per_m: float = 1.0
    collision: float = -1.0
    goal: float = 10.0
    time_per_step: float = 0.0
    discomfort_distance_m: float = 0.2
    discomfort_per_m_s: float = 0.0

    @classmethod
    def crowdnav(cls) -> RewardConfig:
        """The social-navigation reward (docs/crowdnav.md cites each value): success +1 and
        collision -0.25 per step in contact (Chen et al. 2019, CrowdNav), discomfort
        0.5 (d - 0.2 m) per second while the gap d to the nearest person is under 0.2 m
        (CrowdNav's ``discomfort_penalty_factor * time_step``), a time cost of -0.01 per
        step and 0.1 per metre of progress (potential-based shaping, Ng et al. 1999)."""
        return cls(
            progress_per_m=0.1,
            collision=-0.25,
            goal=1.0,
            time_per_step=-0.01,
            discomfort_distance_m=0.2,
            discomfort_per_m_s=0.5,
        )


@dataclasses.dataclass(frozen=True)
class SpawnConfig:
    """How agents start (the paper's density protocol: random starts and goals near the boundary).

    Attributes:
        preferred_speed_mps: mean walking speed v_0 at the start, m/s.
        speed_std_mps: standard deviation of the starting speed, m/s.
        min_speed_mps: starting speeds are drawn again below this, m/s.
        heading_jitter_rad: the start velocity points at the goal up to +- this angle, rad.
        deadline_slack: arrival deadline T = slack * straight-line distance / start speed.
        min_goal_distance_fraction: goals are at least this fraction of the map diagonal away.
        separation_radii: start positions are at least this many agent radii apart.
        candidates: goal candidates tried per agent before taking the farthest one.
    """

    preferred_speed_mps: float = 1.3
    speed_std_mps: float = 0.2
    min_speed_mps: float = 0.5
    heading_jitter_rad: float = math.pi / 12
    deadline_slack: float = 1.0
    min_goal_distance_fraction: float = 0.5
    separation_radii: float = 2.0
    candidates: int = 16


@dataclasses.dataclass(frozen=True)
class ObservationConfig:
    """What each agent observes.

    ``frame="world"``: metres and seconds in world-fixed axes (`nsp_env.env.observation`).
    ``frame="egocentric"`` (the CrowdNav envs only): the goal frame, every entry scaled into
    [-1, 1] (`nsp_env.env.observation.egocentric_observations`).

    Attributes:
        n_neighbours: K nearest neighbours observed.
        neighbour_radius_m: neighbours beyond this are not observed, m.
        n_rays: map rays, evenly spread over 360 degrees starting along +x.
        ray_range_m: rays report at most this distance to an obstacle, m.
        frame: "world" or "egocentric".
        goal_distance_clip_m: egocentric: the goal distance is clipped here and divided by it.
        velocity_scale_mps: egocentric: own velocity is divided by this (and relative
            velocities by twice this), then clipped to [-1, 1].
    """

    n_neighbours: int = 8
    neighbour_radius_m: float = 6.0
    n_rays: int = 16
    ray_range_m: float = 4.0
    frame: Literal["world", "egocentric"] = "world"
    goal_distance_clip_m: float = 10.0
    velocity_scale_mps: float = 2.5

    def __post_init__(self) -> None:
        if self.frame not in ("world", "egocentric"):
            raise ConfigError(f"frame must be 'world' or 'egocentric', got {self.frame!r}")
        for name in ("goal_distance_clip_m", "velocity_scale_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(
                    f"ObservationConfig.{name} must be a positive number, got {value}"
                )


@dataclasses.dataclass(frozen=True)
class CrowdConfig:
    """Everything that defines an episode of the crowd environment.

    Attributes:
        n_agents: N pedestrians per environment.
        max_steps: episode truncation, steps of ``dt`` (300 x 0.4 s = 2 min).
        goal_radius_m: an agent whose step comes within this distance of its goal has arrived, m.
        arrival: "swept" (the step's segment p(t) -> p(t + dt) meets the goal disc: a fast
            agent cannot jump over it) or "endpoint" (only the step's end point is tested, the
            behaviour before swept arrival); `nsp_env.task.arrival`.
        on_goal: "leave" (the agent terminates and leaves the scene) or "respawn" (it gets a new
            goal and walks on; for long runs).
        background_on_goal: the same choice for background agents (those not following the
            step's ``control``); None: the env's default. `CrowdEnv` makes that "respawn", so
            its background crowd keeps its density while learned agents leave (``"leave"``
            is the behaviour before); the simulator on its own (`CrowdSimulator`, the density
            experiment) treats None as ``on_goal``, every agent alike.
        max_acceleration_mps2: bound of the action space (acceleration), m/s^2.
        action_out_of_bounds: "clip" finite out-of-bound actions to the bounds (counted in
            ``infos``) or "error".
        max_desired_speed_mps: cap on |v_des| (keeps late agents from sprinting), m/s.
        agent_radius_m: disc radius for contacts; None uses the scene's (15 px SDD, 0.2 m
            ETH/UCY, 7.5 px built-ins).
        contact_mode: pymunk "sense" (detect only) or "resolve" (non-penetration).
        walls: "solid" keeps discs out of obstacle pixels (`nsp_env.physics.walls`); "none"
            leaves only the paper's soft F_env.
        dt: time step, s (NSP is trained at 0.4 s).
        network_precision: matrix products of the NSP networks, "float32" or "bfloat16"
            (opt-in, for CPUs with AMX / AVX512-BF16: 1.5-2x faster steps from N = 1000 or
            B = 8 up, none at N <= 200; theta within bf16 rounding; state and outputs stay
            float32; docs/performance.md).
        deterministic: True runs every ``reset``, ``step`` and ``observe`` of the simulator on
            one torch thread, so that an episode is bitwise the same whatever
            ``torch.get_num_threads()`` is (CPU matrix products sum in another order with
            more threads; `nsp_env.env.threads`). False (default) uses the caller's thread
            count: episodes are bitwise identical for the same seed and thread count only.
        routes: ``RouteConfig(mode="geodesic")``: geodesic routes round obstacles, reachable
            starts and goals (`nsp_env.routes`); the default ``mode="straight"`` is the paper's
            straight-line goals and sampling, bit for bit.
        stuck: when a pedestrian counts as stuck and whether it replans.
    """

    n_agents: int = 50
    max_steps: int = 300
    goal_radius_m: float = 0.6
    arrival: Literal["swept", "endpoint"] = "swept"
    on_goal: Literal["leave", "respawn"] = "leave"
    background_on_goal: Literal["leave", "respawn"] | None = None
    max_acceleration_mps2: float = 5.0
    action_out_of_bounds: Literal["clip", "error"] = "clip"
    max_desired_speed_mps: float | None = 2.5
    agent_radius_m: float | None = None
    contact_mode: Literal["sense", "resolve"] = "sense"
    walls: Literal["solid", "none"] = "solid"
    dt: float = 0.4
    network_precision: Literal["float32", "bfloat16"] = "float32"
    deterministic: bool = False
    spawn: SpawnConfig = dataclasses.field(default_factory=SpawnConfig)
    observation: ObservationConfig = dataclasses.field(default_factory=ObservationConfig)
    reward: RewardConfig = dataclasses.field(default_factory=RewardConfig)
    routes: RouteConfig = dataclasses.field(default_factory=RouteConfig)
    stuck: StuckConfig = dataclasses.field(default_factory=StuckConfig)

    def __post_init__(self) -> None:
        check_count(self.n_agents, "n_agents")  # an int: 2.5 agents is a mistake, not 2
        check_count(self.max_steps, "max_steps")
        if self.on_goal not in ("leave", "respawn"):
            raise ConfigError(f"on_goal must be 'leave' or 'respawn', got {self.on_goal!r}")
        if self.background_on_goal not in (None, "leave", "respawn"):
            raise ConfigError(
                "background_on_goal must be 'leave', 'respawn' or None (the env's default), "
                f"got {self.background_on_goal!r}"
            )
        if self.arrival not in ("swept", "endpoint"):
            raise ConfigError(f"arrival must be 'swept' or 'endpoint', got {self.arrival!r}")
        if self.action_out_of_bounds not in ("clip", "error"):
            raise ConfigError(
                f"action_out_of_bounds must be 'clip' or 'error', got {self.action_out_of_bounds!r}"
            )
        if self.contact_mode not in ("sense", "resolve"):
            raise ConfigError(
                f"contact_mode must be 'sense' or 'resolve', got {self.contact_mode!r}"
            )
        if self.walls not in ("solid", "none"):
            raise ConfigError(f"walls must be 'solid' or 'none', got {self.walls!r}")
        if self.network_precision not in ("float32", "bfloat16"):
            raise ConfigError(
                f"network_precision must be 'float32' or 'bfloat16', got {self.network_precision!r}"
            )
        if not isinstance(self.deterministic, bool):
            raise ConfigError(f"deterministic must be True or False, got {self.deterministic!r}")
        for name in ("goal_radius_m", "max_acceleration_mps2", "dt"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a positive number, got {value}")
