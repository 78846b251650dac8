"""`CrowdEnv`: the PettingZoo ``ParallelEnv`` edge over the batched `CrowdSimulator`.

Pedestrians walk a scene under NSP-SFM forces (goal attraction with relaxation time tau,
inter-agent repulsion k_nj, environment repulsion k_env from the map). Some or all of them are
exposed to the RL code as agents ``ped_<i>``; the others ("background") are driven inside the
environment by a background policy (``background_policy``: NSP, ORCA, replayed recordings, ...;
docs/policies.md) or, without one, by the crowd model's forces. Every agent counts as a real
neighbour and collider for every other.

Observation (per agent, flat float32 ``Box``, metres / seconds, world-fixed axes)
    [0:2] own velocity; [2:4] vector to goal; [4] time to deadline; then K = 8 neighbours x
    (dx, dy, dvx, dvy, present), nearest first; then 16 ray distances to obstacles
    (`nsp_env.env.observation` has the exact layout, ``observation_size`` its length).
Action
    ``Box(-a_max, a_max, (2,))``: the agent's acceleration (d^2p/dt^2) in m/s^2, world axes
    (x right, y down the map), a_max = ``CrowdConfig.max_acceleration_mps2`` (5 m/s^2).
    NaN / infinite / mis-shaped actions raise; finite out-of-bound ones are clipped and
    reported in ``infos[agent]["action_clipped"]`` (or raise, with action_out_of_bounds="error").
    Speed limit ``max_speed_mps`` (default ``CrowdConfig.max_desired_speed_mps``, 2.5 m/s; None
    or inf for none): an acceleration that would take a learned agent past it is reduced so
    that |v + dt a| = v_max, reported in ``infos[agent]["speed_limited"]`` (as in CrowdNav).
Reward
    progress towards the goal (per metre) + collision penalty (per step in contact) + goal
    bonus, weights in `RewardConfig`.
Termination / truncation
    an agent terminates on reaching its goal (within ``goal_radius_m``) and leaves ``agents``
    (``CrowdConfig.on_goal="leave"``, the default; "respawn": it walks on to a new goal); all
    agents are truncated after ``max_steps`` steps. Background agents that arrive walk on to
    new goals, so the crowd keeps its density (``background_on_goal="respawn"``, the default
    here; "leave" for the behaviour before).
Info (per agent)
    ``forces``: this step's F_goal, F_col, F_env in m/s^2; ``colliding``, ``arrived``,
    ``action_clipped``.
Units
    the simulation runs in the scene's pixels with dt = 0.4 s, as NSP is trained;
    ``metadata["metres_per_pixel"]`` converts. ``state()`` is the global state in metres.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import gymnasium
import numpy as np
import torch
from pettingzoo import ParallelEnv
from torch import Tensor

from nsp_env.env.checks import (
    check_count,
    check_indices,
    check_keywords,
    check_options,
    check_seed,
    is_integer,
)
from nsp_env.env.config import CrowdConfig
from nsp_env.env.simulator import CrowdSimulator, limit_speed
from nsp_env.errors import ConfigError, NSPEnvError, excerpt
from nsp_env.physics.parameters import ParameterSource
from nsp_env.scenes import Scene, load_scene

if TYPE_CHECKING:
    from nsp_env.env.driver import Policy

RESET_OPTIONS = ("positions_px", "goals_px", "velocities_px", "histories_px")
STATE_FEATURES = 7  # x, y, vx, vy, goal x, goal y, alive


class ActionError(NSPEnvError):
    """An action dict or value is malformed."""


_ACTION_FORM = "expected a length-2 real numeric array (acceleration, m/s^2)"


def as_action(value: Any, who: str = "action") -> np.ndarray:
    """``value`` as a float64 ``(2,)`` acceleration, or `ActionError` naming what is wrong.

    Refused (never converted): None, strings (also numeric-looking ones such as ``"1.5"``),
    object, boolean and complex arrays, and anything not of shape ``(2,)``. Finiteness and bounds
    are the caller's checks.
    """
    if value is None:
        raise ActionError(f"{who} is None (not numeric); {_ACTION_FORM}")
    if isinstance(value, torch.Tensor):  # e.g. a policy's output that still tracks gradients
        value = value.detach().cpu()
    try:
        raw = np.asarray(value)
    except (ValueError, TypeError, RuntimeError):  # ragged nested sequences
        raise ActionError(f"{who} is not numeric ({excerpt(value)}); {_ACTION_FORM}") from None
    if raw.dtype.kind not in "iuf":
        kind = {"c": "complex", "b": "boolean", "U": "string", "S": "bytes", "O": "object"}
        raise ActionError(
            f"{who} is not numeric: {kind.get(raw.dtype.kind, str(raw.dtype))} dtype "
            f"({excerpt(value)}); {_ACTION_FORM}"
        )
    if raw.shape != (2,):
        raise ActionError(
            f"{who} has shape {raw.shape}; expected shape (2,) (an acceleration in m/s^2)"
        )
    return raw.astype(np.float64)


def _resolve_learned(learned_agents: int | Sequence[int] | None, n_agents: int) -> np.ndarray:
    if learned_agents is None:
        return np.arange(n_agents)
    if is_integer(learned_agents):
        if not 0 <= learned_agents <= n_agents:
            raise ConfigError(
                f"learned_agents={learned_agents} must be between 0 and n_agents={n_agents}"
            )
        return np.arange(int(learned_agents))
    values = check_indices(learned_agents, "learned_agents")
    index = np.asarray(sorted(set(values)), dtype=np.int64)
    if index.size and (index.min() < 0 or index.max() >= n_agents):
        raise ConfigError(
            f"learned_agents indices must lie in [0, {n_agents}), got {excerpt(index.tolist())}"
        )
    return index


class CrowdEnv(ParallelEnv):
    """A crowd of pedestrians under NSP-SFM forces, as a PettingZoo ``ParallelEnv``.

    Args:
        scene: a scene name ("plaza", "corridor", "crossing", "sdd/coupa_0", "eth_ucy/zara2"),
            a YAML path, or a `Scene`.
        n_agents: N pedestrians (overrides ``config.n_agents``).
        learned_agents: which pedestrians RL code controls: None = all, an int k = the first k,
            or a list of indices; the rest are background agents driven inside the environment
            by ``background_policy`` (else by ``crowd_model``'s forces). They never appear in
            the agent dicts but are real neighbours and colliders of everyone.
        config: episode configuration; defaults to `CrowdConfig` with ``n_agents``. Its
            ``background_on_goal=None`` becomes "respawn" (the background keeps its density).
        crowd_model: source of tau, k_nj, k_env, or its name (``"sf25"``, ``"sf50"``,
            ``"nsp"``, ``"nsp:<checkpoint>"``, see `nsp_env.crowd_models`); when None (and no
            ``background_policy``), the shipped NSP checkpoint, or the hand-tuned social force
            if none is shipped.
        render_mode: None, "rgb_array" or "human".
        data_root: dataset folder for dataset scenes (else NSP_DATA / ../shared/data).
        background_policy: a `nsp_env.env.driver.Policy` for the background agents, e.g.
            ``NSPPolicy.from_checkpoint("sdd")``, ``ORCAPolicy()`` or a ``ReplayPolicy``
            (see `CrowdSimulator` and docs/policies.md). A force-model policy replaces
            ``crowd_model``.
    """

    metadata = {
        "render_modes": ["human", "rgb_array"],
        "name": "crowd_v0",
        "is_parallelizable": True,
        "render_fps": 10,
    }

    def __init__(
        self,
        scene: str | Scene = "plaza",
        n_agents: int | None = None,
        learned_agents: int | Sequence[int] | None = None,
        config: CrowdConfig | None = None,
        crowd_model: ParameterSource | str | None = None,
        render_mode: str | None = None,
        data_root: str | None = None,
        background_policy: Policy | None = None,
        max_speed_mps: float | None = None,
        **unknown: Any,
    ):
        # A misspelt keyword (num_agents) gets a "did you mean", not Python's bare TypeError.
        check_keywords(CrowdEnv.__init__, unknown, {"num_agents": "n_agents"})
        config = config or CrowdConfig()
        if config.background_on_goal is None:
            # The background crowd keeps its density by default: its arrivals walk on to new
            # goals whatever the learned agents do (background_on_goal="leave": as before).
            config = dataclasses.replace(config, background_on_goal="respawn")
        if n_agents is not None:
            config = dataclasses.replace(config, n_agents=check_count(n_agents, "n_agents"))
        learned = _resolve_learned(learned_agents, config.n_agents)  # fail before any loading
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ConfigError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, "
                f"got {render_mode!r}"
            )
        self.scene = load_scene(scene, root=data_root)
        force_config = None
        if crowd_model is None and background_policy is None:
            # The default crowd: NSP when its checkpoint is shipped, else the social force.
            from nsp_env.crowd_models import default_crowd_model

            crowd_model = default_crowd_model()
        if isinstance(crowd_model, str):
            # A crowd model by name ("sf25", "sf50", "nsp", "nsp:<checkpoint>").
            from nsp_env.crowd_models import make_crowd_model

            crowd_model, force_config = make_crowd_model(crowd_model, self.scene, config)
        self._spaces: dict[tuple[str, str], gymnasium.spaces.Box] = {}
        self.sim = CrowdSimulator(
            self.scene,
            config,
            n_envs=1,
            crowd_model=crowd_model,
            force_config=force_config,
            background_policy=background_policy,
        )
        self.config = config
        if max_speed_mps is None:
            max_speed_mps = config.max_desired_speed_mps
        if max_speed_mps is not None and not max_speed_mps > 0:
            raise ConfigError(f"max_speed_mps must be positive (m/s), got {max_speed_mps}")
        self.max_speed_mps = (
            None if max_speed_mps is None or math.isinf(max_speed_mps) else float(max_speed_mps)
        )
        self.render_mode = render_mode
        self._learned = learned
        self._controlled = torch.zeros(1, config.n_agents, dtype=torch.bool)
        self._controlled[0, torch.from_numpy(self._learned)] = True
        self.possible_agents = [f"ped_{i}" for i in self._learned.tolist()]
        names = zip(self.possible_agents, self._learned.tolist(), strict=True)
        self.agent_name_mapping = dict(names)
        self.agents: list[str] = []
        self.metadata = {
            **self.metadata,
            "dt": config.dt,
            "render_fps": round(1.0 / config.dt * 4),
            "metres_per_pixel": self.scene.metres_per_pixel,
            "scene": self.scene.name,
        }
        self._output = None
        self._last_outcome = None

    # -- pickling --------------------------------------------------------------------------
    def __getstate__(self) -> dict:
        """Everything but the viewer (a window or video sink), which `render` re-creates.

        With it, ``pickle`` and ``copy.deepcopy`` of a running env continue bit for bit: the
        simulator's generator, the crowd model's LSTM states and the contact detector
        (`nsp_env.physics.contacts.ContactDetector.__getstate__`) all travel.
        """
        state = self.__dict__.copy()
        state["_output"] = None
        return state

    # -- spaces ----------------------------------------------------------------------------
    # Spaces are constant per env and agent; each agent gets one object, as PettingZoo expects
    # (cached on the instance: a functools.cache on the method would keep every env alive).
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        """Flat float32 observation of one agent (layout in the module docstring)."""
        key = ("observation", agent)
        if key not in self._spaces:
            self._index(agent)
            size = (self.sim.observation_size,)
            self._spaces[key] = gymnasium.spaces.Box(-np.inf, np.inf, size, np.float32)
        return self._spaces[key]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        """Acceleration in m/s^2, bounded by ``max_acceleration_mps2``."""
        key = ("action", agent)
        if key not in self._spaces:
            self._index(agent)
            a = self.config.max_acceleration_mps2
            self._spaces[key] = gymnasium.spaces.Box(-a, a, (2,), np.float32)
        return self._spaces[key]

    @property
    def state_space(self) -> gymnasium.spaces.Box:
        """Global state: all N pedestrians x (x, y, vx, vy, goal x, goal y, alive), metres."""
        return gymnasium.spaces.Box(
            -np.inf, np.inf, (self.config.n_agents * STATE_FEATURES,), np.float32
        )

    def _index(self, agent: str) -> int:
        try:
            return self.agent_name_mapping[agent]
        except KeyError:
            raise ActionError(
                f"unknown agent {agent!r}; this env's agents are ped_<i> for i in "
                f"{self._learned.tolist()[:10]}{'...' if len(self._learned) > 10 else ''}"
            ) from None

    # -- episode ---------------------------------------------------------------------------
    def reset(
        self, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        """Start an episode. ``options`` may give ``positions_px``, ``goals_px`` and
        ``velocities_px`` ([N, 2], px and px/s), or ``histories_px`` ([N, L, 2] observed
        positions, px, ``dt`` apart, ending at the start; the crowd warms up on them) with
        ``goals_px`` (`CrowdSimulator.reset`)."""
        seed = check_seed(seed)
        options = check_options(options)
        unknown = sorted(map(str, set(options) - set(RESET_OPTIONS)))
        if unknown:
            # PettingZoo's own API test passes arbitrary options, so they are ignored, loudly.
            warnings.warn(
                f"ignoring unknown reset options {excerpt(unknown)}; "
                f"known: {', '.join(RESET_OPTIONS)}",
                stacklevel=2,
            )
        self.sim.reset(seed=seed, **{k: options[k] for k in RESET_OPTIONS if k in options})
        self.agents = list(self.possible_agents)
        self._last_outcome = None
        obs = self.sim.observe()[0].numpy()
        observations = {a: obs[i] for a, i in self.agent_name_mapping.items()}
        infos = {a: {} for a in self.agents}
        return observations, infos

    def _actions_to_tensor(self, actions: Mapping[str, Any]) -> tuple[torch.Tensor, np.ndarray]:
        unknown = [a for a in actions if a not in self.agent_name_mapping]
        if unknown:
            raise ActionError(
                f"actions given for unknown agents {unknown[:5]}; known agents are "
                f"{self.possible_agents[:5]}..."
            )
        finished = [a for a in actions if a not in self.agents]
        if finished:
            raise ActionError(
                f"actions given for agents that have already terminated or been truncated: "
                f"{finished[:5]}; act only for env.agents"
            )
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ActionError(
                f"no action for live agents {missing[:5]}{'...' if len(missing) > 5 else ''}; "
                "step() needs one action per agent in env.agents"
            )
        n = self.config.n_agents
        index = np.fromiter((self.agent_name_mapping[a] for a in self.agents), np.int64)
        rows = []
        for agent in self.agents:
            rows.append(as_action(actions[agent], f"action for {agent}"))
        values = np.stack(rows) if rows else np.zeros((0, 2))
        bad = ~np.isfinite(values).all(1)
        if bad.any():
            names = [self.agents[i] for i in np.flatnonzero(bad)[:5]]
            raise ActionError(
                f"NaN or infinite actions for agents {names}; actions must be finite "
                "(check the policy's output, e.g. for a division by zero)"
            )
        a_max = self.config.max_acceleration_mps2
        clipped = (np.abs(values) > a_max).any(1)
        if clipped.any() and self.config.action_out_of_bounds == "error":
            names = [self.agents[i] for i in np.flatnonzero(clipped)[:5]]
            raise ActionError(
                f"actions outside [-{a_max}, {a_max}] m/s^2 for agents {names} "
                "(CrowdConfig.action_out_of_bounds='error'); scale the policy's output into "
                "env.action_space(agent), or use action_out_of_bounds='clip'"
            )
        values = np.clip(values, -a_max, a_max) / self.scene.metres_per_pixel
        control = torch.zeros(1, n, 2)
        control[0, torch.from_numpy(index)] = torch.from_numpy(values).to(torch.float32)
        clipped_full = np.zeros(n, dtype=bool)
        clipped_full[index] = clipped
        return control, clipped_full

    def _speed_limit(self, control: Tensor) -> tuple[Tensor, np.ndarray]:
        """Learned agents' accelerations limited to ``max_speed_mps`` (`limit_speed`), and
        ``[N]`` bool, limited or not."""
        if self.max_speed_mps is None:
            return control, np.zeros(self.config.n_agents, dtype=bool)
        v_max = self.max_speed_mps / self.scene.metres_per_pixel
        velocity = self.sim.state.velocity
        control, over = limit_speed(velocity, control, self.config.dt, v_max, self._controlled)
        return control, over[0].numpy()

    def step(self, actions: Mapping[str, Any]):
        """One 0.4 s step for every pedestrian; returns the five PettingZoo dicts."""
        if not self.agents:
            raise RuntimeError("the episode is over (no live agents); call reset()")
        control, clipped = self._actions_to_tensor(actions)
        control, limited = self._speed_limit(control)
        outcome = self.sim.step(control=control, controlled=self._controlled)
        self._last_outcome = outcome
        mpp = self.scene.metres_per_pixel
        obs = self.sim.observe()[0].numpy()
        reward = outcome.reward[0].numpy()
        terminated = outcome.terminated[0].numpy()
        colliding = outcome.colliding[0].numpy()
        arrived = outcome.arrived[0].numpy()
        stuck = outcome.stuck[0].numpy()
        truncated = bool(outcome.truncated[0])
        f_goal = (outcome.forces.goal[0] * mpp).numpy()
        f_col = (outcome.forces.pedestrian[0] * mpp).numpy()
        f_env = (outcome.forces.environment[0] * mpp).numpy()
        live = [(a, self.agent_name_mapping[a]) for a in self.agents]
        observations = {a: obs[i] for a, i in live}
        rewards = {a: float(reward[i]) for a, i in live}
        terminations = {a: bool(terminated[i]) for a, i in live}
        truncations = {a: truncated for a, _ in live}
        infos = {
            a: {
                "forces": {"goal": f_goal[i], "pedestrian": f_col[i], "environment": f_env[i]},
                "colliding": bool(colliding[i]),
                "arrived": bool(arrived[i]),
                "stuck": bool(stuck[i]),
                "action_clipped": bool(clipped[i]),
                "speed_limited": bool(limited[i]),
            }
            for a, i in live
        }
        self.agents = [a for a, i in live if not (terminated[i] or truncated)]
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """Global state ``[N * 7]`` float32: each pedestrian's (x, y, vx, vy, gx, gy, alive), m."""
        s = self.sim._require_state()
        mpp = self.scene.metres_per_pixel
        parts = [s.position[0] * mpp, s.velocity[0] * mpp, s.goal[0] * mpp, s.alive[0, :, None]]
        return torch.cat([p.to(torch.float32) for p in parts], -1).reshape(-1).numpy()

    # -- rendering -------------------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        """An RGB frame of the crowd ("rgb_array"), or show it in a window ("human")."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode=...")
            return None
        from nsp_env.render import render_frame

        frame = render_frame(self.scene, **self.sim.render_arrays(learned=self._controlled[0]))
        if self._output is None:
            from nsp_env.render import FrameOutput

            self._output = FrameOutput(self.render_mode, title=f"nsp-env: {self.scene.name}")
        return self._output(frame)

    def close(self) -> None:
        """Release the viewer window, if any."""
        if self._output is not None:
            self._output.close()
            self._output = None
