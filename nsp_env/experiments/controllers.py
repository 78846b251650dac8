"""Controllers of CrowdNav-v0's agent by name, for ``nsp-env navbench``.

A controller maps (observation, env) to the action, an acceleration in m/s^2 inside
``env.action_space``; ``reset(env, seed)`` starts an episode (after ``env.reset``). Names:

* ``p``: a proportional controller to the goal: a = (v_max e_goal - v) / tau, tau = one step;
* ``random``: uniform in the action box (numpy generator seeded by the episode's seed);
* ``nsp``, ``nsp:<checkpoint>``, ``sf25``, ``sf50``: the agent follows the crowd model's own
  NSP-SFM forces F_goal + F_col + F_env at the current state (force models as controllers);
* ``cv``, ``orca``, ``lstm``, ``lstm:<checkpoint>``: the project's policies
  (`nsp_env.experiments.drivers`) acting for the agent's slot only;
* ``sb3:<path.zip>`` (PPO) or ``sb3:<algo>:<path.zip>`` (``ppo``, ``sac``, ``td3``, ``a2c``,
  ``ddpg``): a Stable-Baselines3 checkpoint; a ``vecnormalize.pkl`` beside it normalises the
  observations, and actions are mapped from the model's action box to the env's (a model
  trained behind ``RescaleAction(-1, 1)`` acts in [-1, 1]);
* ``ppo`` (the shipped PPO baseline, ``nsp_env/checkpoints/ppo_crowdnav_plaza``) or
  ``ppo:<file.safetensors>``: a PPO actor as a plain torch MLP (`nsp_env.experiments.ppo_policy`;
  no SB3 needed), social task only;
* ``module:callable``: ``callable(observation, env) -> action`` (m/s^2); if it has a
  ``reset(env, seed)`` attribute, that is called at each episode's start.

Two tasks (``nsp-env navbench --task``): ``classic`` drives one `CrowdNavEnv` (world axes,
``__call__`` per episode); ``social`` drives B episodes of the social-navigation task in one
`CrowdNavVectorEnv` through ``reset_batch(env, seeds)`` and ``act_batch(observations, env)``
(``[B, 2]``). ``frame`` says in which axes ``act_batch`` answers: ``"world"`` (map axes, m/s^2;
navbench turns them into the task's goal frame) or ``"task"`` (the env's own action space: the
learned policies and random actions). In social mode ``module:callable`` gets the batch:
``callable(observations [B, D], env) -> [B, 2]`` world-axes m/s^2 and ``reset(env, seeds)``.
"""

from __future__ import annotations

import pickle
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor

from nsp_env.errors import ConfigError
from nsp_env.experiments.drivers import build_driver, is_force_model, user_callable
from nsp_env.physics.step import compute_forces

#: Built-in controller names (besides ``nsp:``, ``lstm:``, ``sb3:`` and ``module:callable``).
BUILTIN_CONTROLLERS = ("p", "random", "nsp", "sf25", "sf50", "cv", "orca", "lstm", "ppo")
SB3_ALGORITHMS = ("ppo", "sac", "td3", "a2c", "ddpg")
#: Display names of the built-ins in tables.
CONTROLLER_LABELS = {
    "p": "P-controller",
    "random": "random",
    "nsp": "NSP-SFM",
    "sf25": "social force (sf25)",
    "sf50": "social force (sf50)",
    "cv": "constant velocity",
    "orca": "ORCA",
    "lstm": "LSTM predictor",
    "ppo": "PPO (shipped)",
}


class Controller(Protocol):
    """Drives CrowdNav-v0's agent."""

    frame: str  # "world" or "task": the axes of act_batch's actions (module docstring)

    def reset(self, env: Any, seed: int) -> None: ...

    def __call__(self, observation: np.ndarray, env: Any) -> np.ndarray: ...

    def reset_batch(self, env: Any, seeds: list[int]) -> None: ...

    def act_batch(self, observations: np.ndarray, env: Any) -> np.ndarray: ...


def _box(env: Any, action: np.ndarray) -> np.ndarray:
    return np.clip(action, env.action_space.low, env.action_space.high).astype(np.float32)


def _agent(env: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position, velocity, goal) of the controlled agent, m and m/s."""
    s, mpp = env.sim.state, env.scene.metres_per_pixel
    return (
        s.position[0, 0].double().numpy() * mpp,
        s.velocity[0, 0].double().numpy() * mpp,
        s.goal[0, 0].double().numpy() * mpp,
    )


class GoalPController:
    """a = (v_max e_goal - v) / tau: steer straight for the goal at the speed limit (ignores
    everyone; the baseline a social navigation method has to beat on safety)."""

    def __init__(self, speed_mps: float | None = None, tau_s: float | None = None):
        self.speed_mps, self.tau_s = speed_mps, tau_s

    def reset(self, env: Any, seed: int) -> None:
        """Nothing to remember."""

    def __call__(self, observation: np.ndarray, env: Any) -> np.ndarray:
        position, velocity, goal = _agent(env)
        speed = self.speed_mps or env.max_speed_mps or 2.5
        to_goal = goal - position
        distance = float(np.linalg.norm(to_goal))
        # Slow down inside the last step so as not to overshoot a goal disc it could stop in.
        want = to_goal / max(distance, 1e-9) * min(speed, distance / env.config.dt)
        return _box(env, (want - velocity) / (self.tau_s or env.config.dt))

    frame = "world"

    def reset_batch(self, env: Any, seeds: list[int]) -> None:
        """Nothing to remember."""

    def act_batch(self, observations: np.ndarray, env: Any) -> np.ndarray:
        """``[B, 2]`` world-axes accelerations of the B controlled agents (as ``__call__``)."""
        s, mpp = env.sim.state, env.scene.metres_per_pixel
        position = s.position[:, 0].double().cpu().numpy() * mpp
        velocity = s.velocity[:, 0].double().cpu().numpy() * mpp
        to_goal = s.goal[:, 0].double().cpu().numpy() * mpp - position
        speed = self.speed_mps or env.max_speed_mps or 2.5
        distance = np.linalg.norm(to_goal, axis=-1, keepdims=True)
        want = to_goal / np.maximum(distance, 1e-9) * np.minimum(speed, distance / env.config.dt)
        a_max = env.config.max_acceleration_mps2
        accel = (want - velocity) / (self.tau_s or env.config.dt)
        return np.clip(accel, -a_max, a_max).astype(np.float32)


class RandomController:
    """Uniform actions in the box, from a generator seeded by the episode's seed."""

    def reset(self, env: Any, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, observation: np.ndarray, env: Any) -> np.ndarray:
        return self.rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)

    #: Uniform in the env's own action box: a box is not rotation-invariant, so sampling in
    #: world axes and turning into the goal frame would not be uniform in the task's box.
    frame = "task"

    def reset_batch(self, env: Any, seeds: list[int]) -> None:
        # One generator per episode, seeded by its seed: episode i's actions do not depend on
        # how the seeds are batched. Drawing 2 numbers per episode and step is negligible.
        self.rngs = [np.random.default_rng(s) for s in seeds]

    def act_batch(self, observations: np.ndarray, env: Any) -> np.ndarray:
        low, high = env.single_action_space.low, env.single_action_space.high
        return np.stack([rng.uniform(low, high) for rng in self.rngs]).astype(np.float32)


class PolicyController:
    """A batched `policies` Policy (or a force model) acting for the agent's slot only.

    Force models compute their forces with their own hyperparameters (``force_config``, e.g.
    the NSP checkpoint's r_col), not the background crowd's. The policy draws from a generator
    of its own seeded by the episode's seed, never from the env's.
    """

    def __init__(self, name: str):
        self.name = name
        self._built_for: tuple | None = None  # (scene, config) the driver was built for

    def _build(self, env: Any) -> None:
        driver = build_driver(self.name, env.scene, env.config)
        self.force_config = driver.force_config
        self.source = driver.crowd_model
        self.policy = driver.background_policy
        self._built_for = (env.scene, env.config)

    def _start(self, env: Any, n_envs: int, seed: int) -> None:
        """Take slot 0 of each of the ``n_envs`` crowds; the policy's draws are seeded."""
        built = self._built_for
        if built is None or built[0] is not env.scene or built[1] != env.config:
            self._build(env)  # a new scene: obstacles (ORCA), checkpoint (nsp on ETH/UCY)
        self.mask = torch.zeros(n_envs, env.config.n_agents, dtype=torch.bool)
        self.mask[:, 0] = True
        self.mask = self.mask.to(env.sim.device)
        generator = torch.Generator().manual_seed(int(seed))
        if self.policy is None:
            self.source.reset(env.sim.state)
        else:
            self.policy.reset(env.sim, self.mask, generator)

    def _accelerations(self, env: Any) -> Tensor:
        """``[B, N, 2]`` px/s^2: the model's forces, or the policy's actions for its slots."""
        if self.policy is None:
            forces, _, _ = compute_forces(
                env.sim.state, env.sim.field, self.source, self.force_config
            )
            return forces.total
        return self.policy.act(env.sim, self.mask)

    def reset(self, env: Any, seed: int) -> None:
        self._start(env, 1, seed)

    def __call__(self, observation: np.ndarray, env: Any) -> np.ndarray:
        accel = self._accelerations(env)
        return _box(env, accel[0, 0].double().numpy() * env.scene.metres_per_pixel)

    frame = "world"

    def reset_batch(self, env: Any, seeds: list[int]) -> None:
        """Start B episodes: the agents of slot 0 of all B crowds are this policy's."""
        self._start(env, env.num_envs, seeds[0])

    def act_batch(self, observations: np.ndarray, env: Any) -> np.ndarray:
        accel = self._accelerations(env)
        a_max = env.config.max_acceleration_mps2
        world = accel[:, 0].double().cpu().numpy() * env.scene.metres_per_pixel
        return np.clip(world, -a_max, a_max).astype(np.float32)


class SB3Controller:
    """A Stable-Baselines3 checkpoint (deterministic actions)."""

    def __init__(self, path: str, algorithm: str = "ppo"):
        try:
            import stable_baselines3 as sb3
        except ImportError:
            raise ConfigError(
                "sb3: controllers need stable-baselines3; pip install -e '.[rl]'"
            ) from None
        file = Path(path)
        if not file.is_file():
            raise ConfigError(f"SB3 checkpoint {path} not found; give the path to the model .zip")
        self.model = getattr(sb3, algorithm.upper()).load(file, device="cpu")
        stats = file.with_name("vecnormalize.pkl")
        self.normaliser = None
        if stats.is_file():
            with stats.open("rb") as f:  # VecNormalize pickles its statistics, not the envs
                self.normaliser = pickle.load(f)

    def reset(self, env: Any, seed: int) -> None:
        """Deterministic policy, nothing to reset; the model must read the env's observations."""
        expected, given = self.model.observation_space.shape, env.observation_space.shape
        if expected != given:
            raise ConfigError(
                f"the SB3 model reads observations of shape {expected}, but navbench's "
                f"classic task gives {given} (CrowdNavEnv: world-axes observations and "
                "actions); a model trained on CrowdNavVectorEnv's social-navigation task "
                "(egocentric, goal-frame actions) is scored with --task social"
            )

    #: An SB3 model acts in the action space of the task it was trained on.
    frame = "task"

    def reset_batch(self, env: Any, seeds: list[int]) -> None:
        expected, given = self.model.observation_space.shape, env.single_observation_space.shape
        if expected != given:
            raise ConfigError(
                f"the SB3 model reads observations of shape {expected}, but navbench's social "
                f"task gives {given} (CrowdNavVectorEnv's egocentric observations); a model "
                "trained on CrowdNavEnv's classic task is scored with --task classic"
            )

    def act_batch(self, observations: np.ndarray, env: Any) -> np.ndarray:
        obs = observations
        if self.normaliser is not None:
            obs = self.normaliser.normalize_obs(obs)
        action, _ = self.model.predict(obs, deterministic=True)
        low, high = self.model.action_space.low, self.model.action_space.high
        unit = (np.clip(action, low, high) - low) / (high - low)
        box = env.single_action_space
        return (box.low + unit * (box.high - box.low)).astype(np.float32)

    def __call__(self, observation: np.ndarray, env: Any) -> np.ndarray:
        obs = observation[None]
        if self.normaliser is not None:
            obs = self.normaliser.normalize_obs(obs)
        action, _ = self.model.predict(obs, deterministic=True)
        low, high = self.model.action_space.low, self.model.action_space.high
        unit = (np.clip(action[0], low, high) - low) / (high - low)
        return _box(
            env, env.action_space.low + unit * (env.action_space.high - env.action_space.low)
        )


class CallableController:
    """``fn(observation, env) -> action``; ``fn.reset(env, seed)`` at each start if present."""

    def __init__(self, fn: Callable):
        self.fn = fn

    def reset(self, env: Any, seed: int) -> None:
        reset = getattr(self.fn, "reset", None)
        if callable(reset):
            reset(env, seed)

    def __call__(self, observation: np.ndarray, env: Any) -> np.ndarray:
        return np.asarray(self.fn(observation, env), dtype=np.float32)

    frame = "world"

    def reset_batch(self, env: Any, seeds: list[int]) -> None:
        reset = getattr(self.fn, "reset", None)
        if callable(reset):
            reset(env, list(seeds))

    def act_batch(self, observations: np.ndarray, env: Any) -> np.ndarray:
        action = np.asarray(self.fn(observations, env), dtype=np.float32)
        if action.shape != (env.num_envs, 2):
            raise ConfigError(
                f"the controller returned actions of shape {list(action.shape)}; in navbench's "
                f"social task it gets the batch of observations [B, D] and must return [B, 2] "
                f"= [{env.num_envs}, 2] world-axes accelerations, m/s^2"
            )
        return action


class PPOController:
    """A PPO actor from a safetensors file (`nsp_env.experiments.ppo_policy`), deterministic;
    the social task only (its observations and goal-frame actions)."""

    frame = "task"

    def __init__(self, path: str | None = None):
        from nsp_env.experiments.ppo_policy import load_ppo_policy

        self.path = path
        self.actor, self.card = load_ppo_policy(path)

    def reset(self, env: Any, seed: int) -> None:
        raise ConfigError(
            "the PPO policy was trained on the social-navigation task (CrowdNavVectorEnv's "
            "egocentric observations and goal-frame actions); score it with --task social"
        )

    def __call__(self, observation: np.ndarray, env: Any) -> np.ndarray:
        raise ConfigError("the PPO policy acts in the social task only; use --task social")

    def reset_batch(self, env: Any, seeds: list[int]) -> None:
        from nsp_env.experiments.ppo_policy import load_ppo_policy

        # Checks the observation size against the env (ConfigError naming both).
        self.actor, self.card = load_ppo_policy(self.path, env.single_observation_space.shape[0])

    def act_batch(self, observations: np.ndarray, env: Any) -> np.ndarray:
        return self.actor.act(observations).numpy()


def make_controller(name: str) -> Controller:
    """The controller of a name (module docstring); ValueError naming the choices otherwise."""
    if name == "p":
        return GoalPController()
    if name == "random":
        return RandomController()
    if name == "ppo":
        return PPOController()
    if name.startswith("ppo:"):
        return PPOController(name[4:])
    if name.startswith("sb3:"):
        rest = name[4:]
        algorithm, sep, path = rest.partition(":")
        if sep and algorithm.lower() in SB3_ALGORITHMS:
            return SB3Controller(path, algorithm.lower())
        return SB3Controller(rest)
    if is_force_model(name) or name in ("cv", "orca", "lstm") or name.startswith("lstm:"):
        return PolicyController(name)
    if ":" in name:
        return CallableController(user_callable(name, "controller"))
    raise ValueError(
        f"unknown controller {name!r}; choose one of {', '.join(BUILTIN_CONTROLLERS)}, "
        "nsp:<checkpoint>, lstm:<checkpoint>, sb3:<path.zip>, sb3:<algo>:<path.zip>, "
        "ppo:<file.safetensors> or module:callable"
    )


def controller_label(name: str) -> str:
    """The name shown in tables."""
    if name.startswith("ppo:"):
        return f"PPO ({Path(name[4:]).stem})"
    return CONTROLLER_LABELS.get(name, name)
