"""`CrowdNavEnv`: one learned pedestrian or robot crossing an NSP crowd, as a ``gymnasium.Env``.

A thin single-agent edge over the same batched `CrowdSimulator` as the PettingZoo `CrowdEnv`:
the simulator holds ``n_background + 1`` agents; slot 0 is the controlled agent (its
acceleration is the action), slots 1.. are the background crowd, driven inside the simulator by
the background policy (NSP by default once its checkpoint is shipped, else the hand-tuned social
force ``sf25``). Everyone is a neighbour and collider of everyone.

    import gymnasium, nsp_env
    env = gymnasium.make("nsp_env/CrowdNav-v0", scene="plaza", n_background=24)

Observation
    exactly the multi-agent env's per-agent vector for slot 0 (flat float32, metres / seconds,
    world axes): own velocity, vector to goal, time to deadline, the 8 nearest neighbours'
    (dx, dy, dvx, dvy, present), 16 ray distances (layout: `nsp_env.env.observation`).
Action
    ``Box(-a_max, a_max, (2,))``: the agent's acceleration in m/s^2, world axes (x right, y down
    the map), a_max = ``max_acceleration_mps2`` (default ``CrowdConfig.max_acceleration_mps2``).
    NaN / infinite / mis-shaped actions raise `ActionError`; finite out-of-bound ones are
    clipped and reported in ``info["action_clipped"]`` (or raise with
    ``CrowdConfig.action_out_of_bounds="error"``). Speed limit ``max_speed_mps``: the applied
    acceleration is reduced so that the velocity after the step, v + dt a, is at most v_max
    (the position integrates that limited velocity); should wall sliding or contact resolution
    still leave |v| > v_max, the velocity is clipped after the step. ``info["speed_limited"]``.
Reward
    the multi-agent env's, for slot 0: progress towards the goal (per metre) + collision penalty
    (per step in contact) + goal bonus (`RewardConfig`).
Radius
    ``radius_m`` gives the controlled agent its own disc radius (a robot's footprint): it is in
    contact with background agent j when their centres are closer than ``radius_m + r_j``, and
    solid walls keep it ``radius_m`` away from obstacles.
Episode end
    ``terminated`` on reaching the goal (within ``goal_radius_m``), or on a collision when
    ``terminate_on_collision=True``; ``truncated`` after ``max_steps`` steps of 0.4 s.
Info (every step)
    ``collision`` (bool, in contact after this step), ``collision_count`` (steps in contact so
    far), ``min_distance`` (m, centre to centre, to the nearest other agent after this step;
    inf if none; contact when below ``radius_m + crowd_radius_m``) and
    ``episode_min_distance``, ``forces`` (F_goal, F_col, F_env that the crowd model computes
    for the controlled agent this step, m/s^2 - diagnostics: the applied acceleration is the
    action, ``info["acceleration"]``), ``arrived``, ``action_clipped``, ``speed_limited``,
    ``elapsed`` (s); on the last step ``is_success`` and ``episode_metrics`` (the social
    navigation metrics of the episode, `nsp_env.metrics.episode.METRIC_NAMES`); on arrival
    ``time_to_goal`` (s).
Processes
    built inside a worker process (``gymnasium.vector.AsyncVectorEnv``, SB3's
    ``SubprocVecEnv``), the env sets torch to one intra-op thread: torch's OpenMP pool is not
    fork-safe, so without it a forked worker hangs when its parent has run multi-threaded ops.
Randomness
    only the simulator's own ``torch.Generator``: ``reset(seed=s)`` seeds it, ``reset()``
    continues its stream. Gymnasium's ``np_random`` is seeded as the API asks but never used.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
import torch

from nsp_env.crowd_models import default_crowd_model
from nsp_env.env.checks import check_count, check_keywords, check_options, check_seed
from nsp_env.env.config import CrowdConfig
from nsp_env.env.driver import Policy, make_driver
from nsp_env.env.observation import controlled_observations, from_frame, goal_frame
from nsp_env.env.parallel_env import ActionError, as_action
from nsp_env.env.simulator import CrowdSimulator, StepOutcome, limit_speed
from nsp_env.errors import ConfigError, excerpt
from nsp_env.metrics.recorder import EpisodeRecorder
from nsp_env.physics.parameters import ParameterSource
from nsp_env.scenes import Scene, load_scene
from nsp_env.task import discomfort_penalty

RESET_OPTIONS = ("positions_px", "goals_px")
CONTROLLED = 0  #: the controlled agent's slot


@dataclasses.dataclass(frozen=True)
class RobotPreset:
    """A robot's footprint and limits for the controlled agent.

    Attributes:
        radius_m: disc radius, m.
        max_speed_mps: speed limit, m/s.
        max_acceleration_mps2: action bound, m/s^2.
        visible: whether the crowd sees it (`CrowdNavEnv`'s ``robot_visible``).
    """

    radius_m: float
    max_speed_mps: float
    max_acceleration_mps2: float
    visible: bool


#: CrowdNav's robot (Chen et al. 2019; its env config: ``robot.radius = 0.3``,
#: ``robot.v_pref = 1``, ``robot.visible = False``). CrowdNav sets the velocity directly; here
#: reaching v_pref from rest within one 0.4 s step takes 1 / 0.4 = 2.5 m/s^2.
ROBOT_PRESETS: dict[str, RobotPreset] = {
    "crowdnav": RobotPreset(
        radius_m=0.3, max_speed_mps=1.0, max_acceleration_mps2=2.5, visible=False
    ),
}


def apply_robot_preset(
    robot: str | RobotPreset | None,
    radius_m: float | None,
    max_speed_mps: float | None,
    max_acceleration_mps2: float | None,
    robot_visible: bool | None,
) -> tuple[float | None, float | None, float | None, bool]:
    """Fill the arguments not given explicitly from the preset ``robot`` (a name of
    `ROBOT_PRESETS` or a `RobotPreset`); None keeps the pedestrian defaults."""
    if robot is None:
        return (
            radius_m,
            max_speed_mps,
            max_acceleration_mps2,
            (True if robot_visible is None else bool(robot_visible)),
        )
    if isinstance(robot, str):
        if robot not in ROBOT_PRESETS:
            raise ConfigError(
                f"unknown robot preset {robot!r}; known: {', '.join(sorted(ROBOT_PRESETS))} "
                "(or pass a RobotPreset, or radius_m / max_speed_mps / max_acceleration_mps2)"
            )
        robot = ROBOT_PRESETS[robot]
    return (
        robot.radius_m if radius_m is None else radius_m,
        robot.max_speed_mps if max_speed_mps is None else max_speed_mps,
        robot.max_acceleration_mps2 if max_acceleration_mps2 is None else max_acceleration_mps2,
        robot.visible if robot_visible is None else bool(robot_visible),
    )


def invisible_slot(n_envs: int, n_agents: int, slot: int, device: torch.device) -> torch.Tensor:
    """``[B, N]`` visibility mask with ``slot`` invisible (`CrowdSimulator.visible`)."""
    visible = torch.ones(n_envs, n_agents, dtype=torch.bool, device=device)
    visible[:, slot] = False
    return visible


def default_background_policy() -> str:
    """``"nsp"`` when the SDD NSP checkpoint is shipped, else ``"sf25"`` (as ``nsp-env demo``)."""
    return default_crowd_model()


def _crowd_arguments(background_policy: Any, scene: Scene, config: CrowdConfig) -> dict:
    """Keyword arguments of `CrowdSimulator` that make the background follow ``policy``."""
    if isinstance(background_policy, str):
        return make_driver(background_policy, scene, config).simulator_kwargs()
    if isinstance(background_policy, ParameterSource):
        return {"crowd_model": background_policy}
    if isinstance(background_policy, Policy):
        return {"background_policy": background_policy}
    raise TypeError(
        "background_policy must be a crowd model or policy name ('nsp', 'sf25', 'orca', "
        "'lstm', ..., see nsp_env.env.driver.make_driver), a ParameterSource or a "
        "policies.Policy, got "
        f"{type(background_policy).__name__}"
    )


@dataclasses.dataclass(frozen=True)
class CrowdNavSetup:
    """The resolved arguments of a CrowdNav env (single or vector): scene, configuration,
    radii, limits and the background crowd, shared by `CrowdNavEnv` and `CrowdNavVectorEnv`.

    Attributes:
        scene: the loaded scene.
        config: the episode configuration, with ``n_agents = n_background + 1``.
        radius_m: the controlled agent's disc radius, m.
        crowd_radius_m: the background's disc radius, m.
        max_speed_mps: the controlled agent's speed limit, m/s; None for none.
        background_policy: what drives the background (a name, source or policy).
        simulator_arguments: keyword arguments of `CrowdSimulator` (crowd model, force
            configuration or background policy; per-slot radii when the robot's differs).
        robot_visible: whether the crowd sees the controlled agent (a robot preset may hide it).
    """

    scene: Scene
    config: CrowdConfig
    radius_m: float
    crowd_radius_m: float
    max_speed_mps: float | None
    background_policy: Any
    simulator_arguments: dict
    robot_visible: bool = True

    def simulator(self, n_envs: int, device: str | torch.device = "cpu") -> CrowdSimulator:
        """The `CrowdSimulator` of ``n_envs`` such crowds; an invisible controlled agent is
        left out of the crowd's forces."""
        sim = CrowdSimulator(
            self.scene, self.config, n_envs=n_envs, device=device, **self.simulator_arguments
        )
        if not self.robot_visible:
            sim.visible = invisible_slot(n_envs, self.config.n_agents, CONTROLLED, sim.device)
        return sim


def crowdnav_setup(
    scene: str | Scene = "plaza",
    n_background: int | None = 24,
    background_policy: Any = None,
    config: CrowdConfig | None = None,
    max_steps: int | None = None,
    radius_m: float | None = None,
    max_speed_mps: float | None = None,
    max_acceleration_mps2: float | None = None,
    data_root: str | None = None,
    robot: str | RobotPreset | None = None,
    robot_visible: bool | None = None,
) -> CrowdNavSetup:
    """Check and resolve CrowdNav's arguments (`CrowdNavEnv` documents them); the robot
    preset fills the robot arguments not given."""
    radius_m, max_speed_mps, max_acceleration_mps2, robot_visible = apply_robot_preset(
        robot, radius_m, max_speed_mps, max_acceleration_mps2, robot_visible
    )
    config = config or CrowdConfig(on_goal="respawn")
    changes: dict[str, Any] = {}
    if n_background is not None:
        changes["n_agents"] = check_count(n_background, "n_background", minimum=0) + 1
    if max_steps is not None:
        changes["max_steps"] = check_count(max_steps, "max_steps")
    if max_acceleration_mps2 is not None:
        changes["max_acceleration_mps2"] = float(max_acceleration_mps2)
    config = dataclasses.replace(config, **changes)
    scene = load_scene(scene, root=data_root)
    mpp = scene.metres_per_pixel
    crowd_radius_m = (
        scene.agent_radius_px * mpp if config.agent_radius_m is None else config.agent_radius_m
    )
    radii_px = None  # everyone has the crowd's radius
    if radius_m is not None:
        radius_m = float(radius_m)
        if not (math.isfinite(radius_m) and radius_m > 0):
            raise ConfigError(f"radius_m must be a positive number, got {radius_m}")
        if not math.isclose(radius_m, crowd_radius_m, rel_tol=1e-6):
            radii_px = torch.full((config.n_agents,), crowd_radius_m / mpp, dtype=torch.float64)
            radii_px[CONTROLLED] = radius_m / mpp
    if max_speed_mps is None:
        max_speed_mps = config.max_desired_speed_mps
    if max_speed_mps is not None and not max_speed_mps > 0:
        raise ConfigError(f"max_speed_mps must be positive, got {max_speed_mps}")
    if background_policy is None:
        background_policy = default_background_policy()
    arguments = _crowd_arguments(background_policy, scene, config)
    if radii_px is not None:
        arguments["agent_radius_px"] = radii_px
    return CrowdNavSetup(
        scene=scene,
        config=config,
        radius_m=crowd_radius_m if radii_px is None else radius_m,
        crowd_radius_m=crowd_radius_m,
        max_speed_mps=(
            None if max_speed_mps is None or math.isinf(max_speed_mps) else float(max_speed_mps)
        ),
        background_policy=background_policy,
        simulator_arguments=arguments,
        robot_visible=robot_visible,
    )


class CrowdNavEnv(gymnasium.Env):
    """One controlled pedestrian or robot crossing a crowd (module docstring: the semantics).

    Args:
        scene: a scene name ("plaza", "corridor", "crossing", "sdd/coupa_0", ...), a YAML path,
            or a `Scene`.
        n_background: background pedestrians (overrides ``config.n_agents``: N = n_background + 1).
        background_policy: what drives the background crowd: a crowd model or policy name
            ("nsp", "sf25", "sf50", "nsp:<checkpoint>", "cv", "orca", "lstm", "lstm:<checkpoint>",
            "module:callable", through `nsp_env.env.driver.make_driver`), a
            `ParameterSource` (the simulator's ``crowd_model``), or a `policies` Policy object
            (forwarded as the simulator's ``background_policy``: NSPPolicy, SocialForcePolicy,
            ORCAPolicy, ReplayPolicy, ...). None: "nsp" when its checkpoint is shipped, else
            "sf25".
        config: episode configuration; default ``CrowdConfig(on_goal="respawn")`` so that the
            background keeps its density for the whole episode (background agents that arrive
            walk on to a new goal; the controlled agent's episode ends on arrival either way).
        max_steps: step limit (overrides ``config.max_steps``).
        terminate_on_collision: end the episode (``terminated``) at the first contact.
        robot_visible: False makes the controlled agent invisible to the crowd (CrowdNav's
            ``robot.visible = False``): it is nobody's neighbour in the background's F_col /
            NSP, so the crowd does not avoid it; contacts still count. None: visible, or the
            robot preset's.
        robot: a robot preset (``"crowdnav"``: CrowdNav's 0.3 m, 1 m/s, invisible robot, with
            2.5 m/s^2; `ROBOT_PRESETS`) or a `RobotPreset`; it fills radius_m, max_speed_mps,
            max_acceleration_mps2 and robot_visible where those are not given.
        radius_m: the controlled agent's disc radius, m (a robot's footprint); None = the
            crowd's (``config.agent_radius_m``, else the scene's). It is slot 0's radius in the
            simulator: a contact with agent j is ``distance < radius_m + r_j``, solid walls keep
            its centre ``radius_m`` from obstacles, and spawning keeps it
            ``separation_radii * (radius_m + r_j) / 2`` from the others. The background keeps
            the crowd's radius (``crowd_radius_m``); the forces do not use radii.
        max_speed_mps: the controlled agent's speed limit, m/s; None = the crowd's desired-speed
            cap ``config.max_desired_speed_mps`` (2.5 m/s; no limit if that is None too);
            ``math.inf`` = no limit.
        max_acceleration_mps2: the action bound, m/s^2 (overrides
            ``config.max_acceleration_mps2``).
        render_mode: None, "rgb_array" or "human".
        data_root: dataset folder for dataset scenes (else NSP_DATA / ../shared/data).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(
        self,
        scene: str | Scene = "plaza",
        n_background: int | None = 24,
        background_policy: Any = None,
        config: CrowdConfig | None = None,
        max_steps: int | None = None,
        terminate_on_collision: bool = False,
        robot_visible: bool | None = None,
        robot: str | RobotPreset | None = None,
        radius_m: float | None = None,
        max_speed_mps: float | None = None,
        max_acceleration_mps2: float | None = None,
        render_mode: str | None = None,
        data_root: str | None = None,
        **unknown: Any,
    ):
        aliases = {"num_agents": "n_background", "n_agents": "n_background"}
        check_keywords(CrowdNavEnv.__init__, unknown, aliases)
        if multiprocessing.parent_process() is not None:
            # A vector-env worker (AsyncVectorEnv, SB3's SubprocVecEnv): one torch thread. The
            # crowd's tensors are small, and torch's OpenMP pool is not fork-safe: a forked
            # worker whose parent ran multi-threaded torch ops would hang on its first one.
            torch.set_num_threads(1)
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ConfigError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, "
                f"got {render_mode!r}"
            )
        setup = crowdnav_setup(
            scene,
            n_background=n_background,
            background_policy=background_policy,
            config=config,
            max_steps=max_steps,
            radius_m=radius_m,
            max_speed_mps=max_speed_mps,
            max_acceleration_mps2=max_acceleration_mps2,
            data_root=data_root,
            robot=robot,
            robot_visible=robot_visible,
        )
        self.scene, config = setup.scene, setup.config
        mpp = self.scene.metres_per_pixel
        self.config = config
        self.terminate_on_collision = bool(terminate_on_collision)
        self.radius_m = setup.radius_m
        self.crowd_radius_m = setup.crowd_radius_m
        self.max_speed_mps = setup.max_speed_mps
        self.background_policy = setup.background_policy
        self.sim = setup.simulator(n_envs=1)
        self.robot_visible = setup.robot_visible
        self.render_mode = render_mode
        n = config.n_agents
        self._controlled = torch.zeros(1, n, dtype=torch.bool)
        self._controlled[0, CONTROLLED] = True
        a = config.max_acceleration_mps2
        self.action_space = gymnasium.spaces.Box(-a, a, (2,), np.float32)
        if config.observation.frame == "egocentric":  # every entry in [-1, 1]
            k, r = config.observation.n_neighbours, config.observation.n_rays
            low = np.array([0, -1, -1, 0] + [-1, -1, -1, -1, 0] * k + [0] * r, np.float32)
            self.observation_space = gymnasium.spaces.Box(low, np.ones_like(low), dtype=np.float32)
        else:
            self.observation_space = gymnasium.spaces.Box(
                -np.inf, np.inf, (self.sim.observation_size,), np.float32
            )
        self.metadata = {
            **self.metadata,
            "dt": config.dt,
            "render_fps": round(1.0 / config.dt * 4),
            "metres_per_pixel": mpp,
            "scene": self.scene.name,
        }
        self._output = None
        self._done = True
        self._collision_count = 0
        self._episode_min_distance = math.inf
        self._last_outcome: StepOutcome | None = None
        self._recorder = EpisodeRecorder(CONTROLLED)  # info["episode_metrics"] at episode end

    # -- helpers ---------------------------------------------------------------------------
    @property
    def n_background(self) -> int:
        """Background pedestrians."""
        return self.config.n_agents - 1

    def _min_distance(self) -> float:
        """Centre-to-centre distance from the controlled agent to the nearest other agent, m.

        (A controlled agent that arrived and left, on_goal="leave", keeps its last position.)
        """
        s = self.sim.state
        others = s.alive[0].clone()
        others[CONTROLLED] = False
        if not bool(others.any()):
            return math.inf
        d = torch.linalg.vector_norm(s.position[0, others] - s.position[0, CONTROLLED], dim=-1)
        return float(d.min()) * self.scene.metres_per_pixel

    def _observation(self, before=None) -> np.ndarray:
        """Slot 0's observation (`controlled_observations`: the same vector as its row of
        the simulator's ``observe()`` in world axes, built for slot 0 alone).

        On arrival (``before`` given) the simulator has either removed the agent (on_goal
        "leave") or given it a new goal ("respawn"); the terminal observation is then built from
        the state with the agent present and its finished goal, so it shows where it arrived.
        """
        state = self.sim.state
        if before is not None:
            alive, goal = state.alive.clone(), state.goal.clone()
            time_left = state.time_left.clone()
            alive[0, CONTROLLED] = True
            goal[0, CONTROLLED] = before.goal[0, CONTROLLED]
            time_left[0, CONTROLLED] = before.time_left[0, CONTROLLED] - self.config.dt
            state = state.replace(alive=alive, goal=goal, time_left=time_left)
        left = torch.tensor([1.0 - self.sim.step_count / self.config.max_steps])
        obs = controlled_observations(
            state,
            CONTROLLED,
            self.sim.rays,
            self.scene.metres_per_pixel,
            self.config.observation,
            left,
        )
        return obs[0].numpy()

    def _validate(self, action: Any) -> tuple[np.ndarray, bool]:
        value = as_action(action)
        if not np.isfinite(value).all():
            raise ActionError(
                f"NaN or infinite action {value.tolist()}; actions must be finite "
                "(check the policy's output, e.g. for a division by zero)"
            )
        a_max = self.config.max_acceleration_mps2
        clipped = bool((np.abs(value) > a_max).any())
        if clipped and self.config.action_out_of_bounds == "error":
            raise ActionError(
                f"action {value.tolist()} outside [-{a_max}, {a_max}] m/s^2 "
                "(CrowdConfig.action_out_of_bounds='error'); scale the policy's output into "
                "env.action_space, or use action_out_of_bounds='clip'"
            )
        return np.clip(value, -a_max, a_max), clipped

    def _clip_velocity(self) -> bool:
        """After the step: clip the controlled agent's speed to v_max if it still exceeds it."""
        if self.max_speed_mps is None:
            return False
        s = self.sim.state
        v_max = self.max_speed_mps / self.scene.metres_per_pixel
        v = s.velocity[0, CONTROLLED]
        speed = float(torch.linalg.vector_norm(v))
        if speed <= v_max * (1 + 1e-6):
            return False
        velocity = s.velocity.clone()
        velocity[0, CONTROLLED] = v * (v_max / speed)
        self.sim.state = s.replace(velocity=velocity)
        return True

    # -- gymnasium API ---------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        """Start an episode; ``options`` may give ``positions_px`` / ``goals_px`` ([N, 2], px,
        slot 0 = the controlled agent)."""
        seed = check_seed(seed)  # gymnasium's rule (an int >= 0) with torch's bound (< 2**64)
        options = check_options(options)
        super().reset(seed=seed)  # seeds np_random as the API requires; the crowd never uses it
        unknown = sorted(map(str, set(options) - set(RESET_OPTIONS)))
        if unknown:
            raise ConfigError(
                f"unknown reset options {excerpt(unknown)}; known: {', '.join(RESET_OPTIONS)}"
            )
        self.sim.reset(seed=seed, **options)
        self._clip_velocity()
        self._recorder.start(self.sim)
        self._done = False
        self._collision_count = 0
        self._last_outcome = None
        d = self._min_distance()
        self._episode_min_distance = d
        goal = self.sim.state.goal[0, CONTROLLED] - self.sim.state.position[0, CONTROLLED]
        info = {
            "min_distance": d,
            "goal_distance": float(torch.linalg.vector_norm(goal)) * self.scene.metres_per_pixel,
        }
        if self.render_mode == "human":
            self.render()
        return self._observation(), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """One 0.4 s step of the whole crowd; slot 0 accelerates by ``action`` (m/s^2)."""
        if self._done:
            raise RuntimeError("the episode is over (or was never started); call reset()")
        value, clipped = self._validate(action)
        mpp = self.scene.metres_per_pixel
        n = self.config.n_agents
        accel = torch.from_numpy(value).to(torch.float32)[None]
        if self.config.observation.frame == "egocentric":  # actions in the goal frame
            accel = from_frame(accel, goal_frame(self.sim.state, CONTROLLED))
        control = torch.zeros(1, n, 2)
        control[0, CONTROLLED] = accel[0] / mpp
        limited = False
        if self.max_speed_mps is not None:
            v_max = self.max_speed_mps / mpp
            velocity = self.sim.state.velocity
            control, over = limit_speed(velocity, control, self.config.dt, v_max, self._controlled)
            limited = bool(over[0, CONTROLLED])
        before = self.sim.state
        outcome = self.sim.step(control=control, controlled=self._controlled)
        limited = self._clip_velocity() or limited
        self._last_outcome = outcome

        arrived = bool(outcome.arrived[0, CONTROLLED])
        collision = bool(outcome.colliding[0, CONTROLLED])
        self._collision_count += int(collision)
        terminated = arrived or (collision and self.terminate_on_collision)
        truncated = bool(outcome.truncated[0]) and not terminated
        self._done = terminated or truncated
        d = self._min_distance()
        self._episode_min_distance = min(self._episode_min_distance, d)
        f = outcome.forces
        elapsed = self.sim.step_count * self.config.dt
        info: dict[str, Any] = {
            "collision": collision,
            "collision_count": self._collision_count,
            "min_distance": d,
            "episode_min_distance": self._episode_min_distance,
            "forces": {
                "goal": (f.goal[0, CONTROLLED] * mpp).numpy(),
                "pedestrian": (f.pedestrian[0, CONTROLLED] * mpp).numpy(),
                "environment": (f.environment[0, CONTROLLED] * mpp).numpy(),
            },
            "acceleration": (outcome.physics.acceleration[0, CONTROLLED] * mpp).numpy(),
            "arrived": arrived,
            "action_clipped": clipped,
            "speed_limited": limited,
            "elapsed": elapsed,
        }
        if arrived:
            info["time_to_goal"] = elapsed
        self._recorder.record(self.sim, outcome.colliding)
        if self._done:
            info["is_success"] = arrived
            info["episode_metrics"] = self._recorder.finish(
                torch.tensor([arrived]), torch.tensor([truncated])
            )[0]
        obs = self._observation(before if arrived else None)
        if self.render_mode == "human":
            self.render()
        reward = float(outcome.reward[0, CONTROLLED])
        rw = self.config.reward
        if rw.discomfort_per_m_s != 0.0:
            gap = torch.tensor(d - self.radius_m - self.crowd_radius_m)
            reward += float(discomfort_penalty(gap, torch.tensor(collision), rw, self.config.dt))
        return obs, reward, terminated, truncated, info

    # -- rendering -------------------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        """An RGB frame ("rgb_array"), or show it in a window ("human"); the controlled agent
        is marked as learned."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode=...")
            return None
        if self.sim.state is None:
            raise RuntimeError("call reset() before render()")
        from nsp_env.render import render_frame

        t = self.sim.step_count * self.config.dt
        frame = render_frame(
            self.scene,
            **self.sim.render_arrays(learned=self._controlled[0]),
            text=f"{self.scene.name}  t = {t:5.1f} s  collisions: {self._collision_count}",
        )
        if self._output is None:
            from nsp_env.render import FrameOutput

            self._output = FrameOutput(
                self.render_mode, title=f"nsp-env CrowdNav: {self.scene.name}"
            )
        return self._output(frame)

    def close(self) -> None:
        """Release the viewer window, if any."""
        if self._output is not None:
            self._output.close()
            self._output = None
