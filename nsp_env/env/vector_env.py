"""`CrowdNavVectorEnv`: B CrowdNav environments in one batched `CrowdSimulator` tensor step.

A ``gymnasium.vector.VectorEnv`` with the semantics of `CrowdNavEnv` per environment: slot 0 of
each of the B crowds is the controlled agent, slots 1.. its background; one call of
``CrowdSimulator.step`` advances all B crowds, and observations are built for the B controlled
agents only (`nsp_env.env.observation.agent_observations`).

    import gymnasium, nsp_env
    envs = gymnasium.make_vec("nsp_env/CrowdNav-v0", num_envs=64,
                              vectorization_mode="vector_entry_point", scene="corridor",
                              n_background=20, background_policy="sf25")

Task
    by default the social-navigation task (`default_vector_config`): egocentric goal-frame
    observations in [-1, 1] with goal-frame actions (`ObservationConfig(frame="egocentric")`),
    `RewardConfig.crowdnav` (success, collision, discomfort, time cost, progress shaping) and a
    background that keeps its density. ``config=CrowdConfig(on_goal="respawn")`` is
    `CrowdNavEnv`'s world-axes task. Spaces are bounded wherever the values are.
Autoreset
    ``AutoresetMode.SAME_STEP`` (``metadata["autoreset_mode"]``): the step that ends an episode
    (arrival, collision with ``terminate_on_collision``, or the time limit) also starts the
    environment's next one. It returns the new episode's first observation; the ended episode's
    reward and flags; its last observation in ``infos["final_obs"]`` (an object array, None
    for environments that did not finish, mask ``infos["_final_obs"]``) and its last info in
    ``infos["final_info"]``. This is Stable-Baselines3's VecEnv convention as well, and it
    wastes no batched step on a reset (NEXT_STEP would step every finished crowd once with its
    action ignored).
Seeds
    ``reset(seed=s)`` seeds environment b's episode starts with s + b (a list gives one seed per
    environment) and the simulator's generator with s; each autoreset of environment b draws its
    next start from environment b's own generator. In-episode draws (new goals of background
    agents that arrive, NSP's CVAE noise) come from the simulator's one generator, so the whole
    batch is reproducible from s.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from torch import Tensor

from nsp_env.env.checks import check_count, check_seed
from nsp_env.env.config import CrowdConfig, ObservationConfig, RewardConfig
from nsp_env.env.crowdnav import (
    CONTROLLED,
    RobotPreset,
    crowdnav_setup,
)
from nsp_env.env.observation import (
    NEIGHBOUR_FEATURES,
    controlled_observations,
    distances_from,
    from_frame,
    goal_frame,
    observation_size,
)
from nsp_env.env.parallel_env import ActionError
from nsp_env.env.simulator import StepOutcome, limit_speed
from nsp_env.errors import ConfigError
from nsp_env.physics.state import CrowdState
from nsp_env.scenes import Scene
from nsp_env.task import discomfort_penalty, episode_end


def default_vector_config() -> CrowdConfig:
    """The social-navigation task: egocentric observations, `RewardConfig.crowdnav`, and a
    background that keeps its density (``on_goal="respawn"``)."""
    return CrowdConfig(
        on_goal="respawn",
        observation=ObservationConfig(frame="egocentric"),
        reward=RewardConfig.crowdnav(),
    )


def _seeds(seed: int | list[int] | None, n: int) -> list[int]:
    """One seed per environment: s + b for an int, the list itself, fresh entropy for None."""
    if seed is None:
        base = int(np.random.SeedSequence().generate_state(1, dtype=np.uint64)[0] >> 2)
        return [base + b for b in range(n)]
    if not isinstance(seed, (list, tuple)):
        first = check_seed(seed)  # gymnasium's rule: an int >= 0 (torch's bound: < 2**64)
        return [check_seed(first + b) for b in range(n)]
    seeds = [check_seed(s) for s in seed]
    if len(seeds) != n:
        raise ConfigError(f"give one seed per environment ({n}), got {len(seeds)}")
    return seeds


class CrowdNavVectorEnv(gymnasium.vector.VectorEnv):
    """B CrowdNav environments stepped as one tensor batch (module docstring: the semantics).

    Args:
        num_envs: B.
        device: torch device of the simulator.
        Others: as `CrowdNavEnv` (scene, n_background, background_policy, config, max_steps,
            terminate_on_collision, robot_visible, robot, radius_m, max_speed_mps,
            max_acceleration_mps2, data_root); every environment has the same scene and settings.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": ["rgb_array"]}

    def __init__(
        self,
        num_envs: int = 8,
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
        device: str | torch.device = "cpu",
    ):
        num_envs = check_count(num_envs, "num_envs")  # an int: 2.5 environments is a mistake
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if config is None:
            config = default_vector_config()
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
        self.scene, self.config = setup.scene, setup.config
        self.radius_m, self.crowd_radius_m = setup.radius_m, setup.crowd_radius_m
        self.max_speed_mps = setup.max_speed_mps
        self.background_policy = setup.background_policy
        self.terminate_on_collision = bool(terminate_on_collision)
        self.render_mode = render_mode
        self.num_envs = int(num_envs)
        self.sim = setup.simulator(self.num_envs, device)
        self.device = self.sim.device
        self.robot_visible = setup.robot_visible
        b, n = self.num_envs, self.config.n_agents
        self._controlled = torch.zeros(b, n, dtype=torch.bool, device=self.device)
        self._controlled[:, CONTROLLED] = True
        a = self.config.max_acceleration_mps2
        self.single_action_space = gymnasium.spaces.Box(-a, a, (2,), np.float32)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, b)
        low, high = self._observation_bounds()
        self.single_observation_space = gymnasium.spaces.Box(low, high, dtype=np.float32)
        self.observation_space = gymnasium.vector.utils.batch_space(
            self.single_observation_space, b
        )
        mpp = self.scene.metres_per_pixel
        self.metadata = {
            **self.metadata,
            "dt": self.config.dt,
            "metres_per_pixel": mpp,
            "scene": self.scene.name,
        }
        self._generators = [torch.Generator(self.device) for _ in range(b)]
        self._steps = torch.zeros(b, dtype=torch.int64, device=self.device)
        self._collisions = torch.zeros(b, dtype=torch.int64, device=self.device)
        self._min_distance = torch.full((b,), math.inf, device=self.device)
        self._started = False

    # -- spaces ----------------------------------------------------------------------------
    def _observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds that the observation provably respects.

        Egocentric: every entry is scaled and clipped into [-1, 1] (distances and presence
        into [0, 1]). World axes: goal vector within the map's diagonal (walls keep centres on
        the map); time to deadline: an episode starts with at most slack * diagonal / minimum
        speed and loses ``dt`` per step for at most ``max_steps``; neighbour offsets within
        the observation radius; presence 0/1; rays in [0, range]. World velocities have no
        physical bound (the forces are not capped), so those entries stay unbounded.
        """
        cfg, obs_cfg, mpp = self.config, self.config.observation, self.scene.metres_per_pixel
        k, n_rays = obs_cfg.n_neighbours, obs_cfg.n_rays
        if obs_cfg.frame == "egocentric":
            low = [0.0, -1.0, -1.0, 0.0] + [-1.0, -1.0, -1.0, -1.0, 0.0] * k + [0.0] * n_rays
            high = [1.0] * len(low)
        else:
            height, width = self.scene.obstacle_mask.shape
            diagonal_m = math.hypot(height, width) * mpp
            t_max = max(cfg.dt, cfg.spawn.deadline_slack * diagonal_m / cfg.spawn.min_speed_mps)
            t_min = min(0.0, cfg.dt - cfg.max_steps * cfg.dt) - cfg.dt
            inf, r = np.inf, obs_cfg.neighbour_radius_m
            low = [-inf, -inf, -diagonal_m, -diagonal_m, t_min]
            high = [inf, inf, diagonal_m, diagonal_m, t_max]
            low += [-r, -r, -inf, -inf, 0.0] * k + [0.0] * n_rays
            high += [r, r, inf, inf, 1.0] * k + [obs_cfg.ray_range_m] * n_rays
        assert len(low) == observation_size(obs_cfg) and NEIGHBOUR_FEATURES == 5
        return np.asarray(low, np.float32), np.asarray(high, np.float32)

    # -- helpers ---------------------------------------------------------------------------
    def _observe(
        self, state: CrowdState | None = None, distance_px: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """``[B, D]`` observations of the controlled agents and ``[B]`` their distance to the
        nearest other agent, m (inf if none)."""
        state = self.sim.state if state is None else state
        d = distances_from(state, CONTROLLED) if distance_px is None else distance_px
        mpp = self.scene.metres_per_pixel
        left = 1.0 - self._steps.to(torch.float32) / self.config.max_steps
        obs = controlled_observations(
            state, CONTROLLED, self.sim.rays, mpp, self.config.observation, left, distance_px=d
        )
        return obs, d.min(-1).values * mpp

    def _gap_m(self, distance_px: Tensor) -> Tensor:
        """``[B]`` smallest gap (centre distance minus both radii) from the controlled agent
        to another agent, m (inf if none)."""
        radii = self.sim.radii_px
        gap = distance_px - radii[:, CONTROLLED, None] - radii
        return gap.min(-1).values * self.scene.metres_per_pixel

    def _actions(self, actions: Any) -> tuple[Tensor, Tensor]:
        """``[B, 2]`` float32 accelerations, m/s^2, checked and clipped; ``[B]`` bool clipped."""
        try:
            value = torch.as_tensor(np.asarray(actions, dtype=np.float64))
        except (TypeError, ValueError):
            raise ActionError(
                f"actions are not numeric ({type(actions).__name__}); expected a [B, 2] = "
                f"[{self.num_envs}, 2] array of accelerations, m/s^2"
            ) from None
        if value.shape != (self.num_envs, 2):
            raise ActionError(
                f"actions have shape {list(value.shape)}; expected [B, 2] = [{self.num_envs}, 2] "
                "(one acceleration in m/s^2 per environment)"
            )
        if not bool(torch.isfinite(value).all()):
            bad = (~torch.isfinite(value)).any(-1).nonzero().squeeze(-1).tolist()
            raise ActionError(
                f"NaN or infinite actions in environments {bad}; actions must be finite "
                "(check the policy's output, e.g. for a division by zero)"
            )
        a_max = self.config.max_acceleration_mps2
        clipped = (value.abs() > a_max).any(-1)
        if bool(clipped.any()) and self.config.action_out_of_bounds == "error":
            raise ActionError(
                f"actions of environments {clipped.nonzero().squeeze(-1).tolist()} lie outside "
                f"[-{a_max}, {a_max}] m/s^2 (CrowdConfig.action_out_of_bounds='error'); scale "
                "the policy's output into env.single_action_space, or use 'clip'"
            )
        value = value.clamp(-a_max, a_max).to(self.device, torch.float32)
        return value, clipped.to(self.device)

    def _clip_speed(self) -> Tensor:
        """After the step: ``[B]`` bool, the controlled agent's speed still exceeded v_max and
        was clipped to it (wall sliding or contact resolution)."""
        if self.max_speed_mps is None:
            return torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        s = self.sim.state
        v_max = self.max_speed_mps / self.scene.metres_per_pixel
        v = s.velocity[:, CONTROLLED]
        speed = torch.linalg.vector_norm(v, dim=-1)
        over = speed > v_max * (1 + 1e-6)
        if bool(over.any()):
            velocity = s.velocity.clone()
            scale = (v_max / speed.clamp_min(v_max)).unsqueeze(-1)
            velocity[:, CONTROLLED] = torch.where(over[:, None], v * scale, v)
            self.sim.state = s.replace(velocity=velocity)
        return over

    def _terminal_state(self, before: CrowdState, arrived: Tensor) -> CrowdState:
        """The state as the finished episodes ended: an agent that arrived keeps its reached
        goal (the simulator has already given it a new one, or removed it with "leave")."""
        s = self.sim.state
        if not bool(arrived.any()):
            return s
        goal, time_left, alive = s.goal.clone(), s.time_left.clone(), s.alive.clone()
        goal[:, CONTROLLED] = torch.where(
            arrived[:, None], before.goal[:, CONTROLLED], goal[:, CONTROLLED]
        )
        time_left[:, CONTROLLED] = torch.where(
            arrived, before.time_left[:, CONTROLLED] - self.config.dt, time_left[:, CONTROLLED]
        )
        alive[:, CONTROLLED] |= arrived
        return s.replace(goal=goal, time_left=time_left, alive=alive)

    def _restart(self, done: Tensor) -> None:
        """Start the next episodes of the environments in ``done`` (``[B]`` bool)."""
        self.sim.reset_envs(done, self._generators)
        self._clip_speed()
        self._steps[done] = 0
        self._collisions[done] = 0

    # -- gymnasium API ---------------------------------------------------------------------
    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start new episodes in all B environments (module docstring: the seeds)."""
        if options:
            raise ConfigError(
                f"unknown reset options {sorted(options)}; CrowdNavVectorEnv takes none "
                "(set starts and goals through CrowdNavEnv or CrowdSimulator.reset)"
            )
        seeds = _seeds(seed, self.num_envs)
        if seed is not None:
            self._np_random, self._np_random_seed = gymnasium.utils.seeding.np_random(seeds[0])
        for generator, s in zip(self._generators, seeds, strict=True):
            generator.manual_seed(s)
        self.sim.reset(seed=seeds[0])
        every = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        self._restart(every)  # each environment's start from its own generator
        obs, distance = self._observe()
        self._min_distance = distance.clone()
        goal = self.sim.state.goal[:, CONTROLLED] - self.sim.state.position[:, CONTROLLED]
        goal_m = torch.linalg.vector_norm(goal, dim=-1) * self.scene.metres_per_pixel
        self._started = True
        return obs.cpu().numpy(), {
            "min_distance": distance.cpu().numpy(),
            "goal_distance": goal_m.cpu().numpy(),
        }

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One 0.4 s step of all B crowds; the controlled agents accelerate by ``actions``
        (``[B, 2]``, m/s^2). Finished environments restart in the same step."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        value, clipped = self._actions(actions)
        mpp = self.scene.metres_per_pixel
        b, n = self.num_envs, self.config.n_agents
        if self.config.observation.frame == "egocentric":  # actions in the goal frame
            value = from_frame(value, goal_frame(self.sim.state, CONTROLLED))
        control = torch.zeros(b, n, 2, device=self.device)
        control[:, CONTROLLED] = value / mpp
        limited = torch.zeros(b, dtype=torch.bool, device=self.device)
        if self.max_speed_mps is not None:
            v_max = self.max_speed_mps / mpp
            control, over = limit_speed(
                self.sim.state.velocity, control, self.config.dt, v_max, self._controlled
            )
            limited = over[:, CONTROLLED]
        before = self.sim.state
        outcome: StepOutcome = self.sim.step(control=control, controlled=self._controlled)
        limited = limited | self._clip_speed()
        self._steps += 1
        arrived = outcome.arrived[:, CONTROLLED]
        collision = outcome.colliding[:, CONTROLLED]
        self._collisions += collision.to(torch.int64)
        terminated, truncated = episode_end(
            arrived, collision, self._steps, self.config.max_steps, self.terminate_on_collision
        )
        done = terminated | truncated
        terminal = self._terminal_state(before, arrived)
        d_px = distances_from(terminal, CONTROLLED)
        reward = outcome.reward[:, CONTROLLED]
        if self.config.reward.discomfort_per_m_s != 0.0:
            reward = reward + discomfort_penalty(
                self._gap_m(d_px), collision, self.config.reward, self.config.dt
            )
        obs, distance = self._observe(terminal, d_px)
        self._min_distance = torch.minimum(self._min_distance, distance)
        elapsed = self._steps.to(torch.float32) * self.config.dt
        info = {
            "collision": collision,
            "collision_count": self._collisions.clone(),
            "min_distance": distance,
            "episode_min_distance": self._min_distance.clone(),
            "arrived": arrived,
            "action_clipped": clipped,
            "speed_limited": limited,
            "elapsed": elapsed,
            "is_success": arrived,
            "time_to_goal": torch.where(arrived, elapsed, torch.full_like(elapsed, math.nan)),
        }
        infos: dict[str, Any] = {k: v.cpu().numpy() for k, v in info.items()}
        for key in ("is_success", "time_to_goal"):  # meaningful on the last / arrival step
            infos[f"_{key}"] = (done if key == "is_success" else arrived).cpu().numpy()
        reward = reward.cpu().numpy().astype(np.float32)
        obs_np = obs.cpu().numpy()
        if bool(done.any()):
            done_np = done.cpu().numpy()
            final_obs = np.full(b, None, dtype=object)
            for i in np.flatnonzero(done_np):  # per finished env: only the info arrays' rows
                final_obs[i] = obs_np[i].copy()
            final_info = dict(infos)
            final_info.update({f"_{k}": done_np for k in info if f"_{k}" not in final_info})
            self._restart(done)
            fresh, fresh_distance = self._observe()
            obs_np[done_np] = fresh.cpu().numpy()[done_np]
            self._min_distance = torch.where(done, fresh_distance, self._min_distance)
            infos["final_obs"], infos["_final_obs"] = final_obs, done_np
            infos["final_info"], infos["_final_info"] = final_info, done_np
        return (
            obs_np,
            reward,
            terminated.cpu().numpy(),
            truncated.cpu().numpy(),
            infos,
        )

    def render(self) -> np.ndarray | None:
        """An RGB frame of environment 0 (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode=...")
            return None
        if self.sim.state is None:
            raise RuntimeError("call reset() before render()")
        from nsp_env.render import render_frame

        return render_frame(
            self.scene,
            **self.sim.render_arrays(learned=self._controlled[0].cpu()),
            text=f"{self.scene.name}  env 0  t = {float(self._steps[0]) * self.config.dt:5.1f} s",
        )
