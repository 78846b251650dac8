"""Train one PPO policy shared by all learned pedestrians: Stable-Baselines3 through SuperSuit.

SuperSuit turns the PettingZoo ``CrowdEnv`` into a Stable-Baselines3 ``VecEnv`` whose slots are
the agents, so SB3's single-agent PPO trains one ``MlpPolicy`` on every agent's experience
(parameter sharing):

* ``black_death_v3``: an agent that reaches its goal leaves ``env.agents``; black death keeps
  its slot with zero observations and zero rewards until the episode ends, so the vector keeps
  a constant width (CrowdEnv has a fixed ``possible_agents`` and one Box space for all);
* ``pettingzoo_env_to_vec_env_v1``: one vector slot per possible agent;
* ``concat_vec_envs_v1(..., num_cpus=0)``: several copies of the crowd, stepped in-process.

`RLCrowd` prepares the env for this (and for the RLlib / TorchRL examples): actions in
[-1, 1] scaled to the acceleration box, a speed limit for the learned agents (as
``CrowdNavEnv``'s ``max_speed_mps``), ``TimeLimit.truncated`` infos, copies rebuilt from a
factory (SuperSuit copies envs with cloudpickle), and an episode-end flag that SuperSuit's
black death recognises.

    pip install -e ".[rl]"
    python examples/sb3_supersuit.py --timesteps 50000 --out sb3_supersuit

Writes ``<out>/ppo_shared.zip``, ``<out>/vecnormalize.pkl``, ``<out>/learning_curve.png``,
``<out>/results.json``; prints a markdown table of the learned agents' evaluation.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium
import numpy as np
import torch
from pettingzoo.utils.wrappers import BaseParallelWrapper

from nsp_env import crowd_v0
from nsp_env.cli.smoke import parse_with_smoke
from nsp_env.env.config import CrowdConfig
from nsp_env.env.parallel_env import CrowdEnv

#: unit-box actions of the RL code, per agent: {agent: array in [-1, 1]^2}
Actor = Callable[[Mapping[str, np.ndarray], "RLCrowd"], dict[str, np.ndarray]]


# -- the environment --------------------------------------------------------------------------
def default_background() -> str:
    """``"nsp"`` when the SDD NSP checkpoint is shipped, else the social force ``"sf25"``."""
    from nsp_env.models.registry import shipped_checkpoints

    return "nsp" if "sdd" in shipped_checkpoints() else "sf25"


def background_policy(name: str):
    """A `policies` Policy for the background crowd by name: nsp, nsp:<checkpoint>, sf25, sf50."""
    from policies import NSPPolicy, SocialForcePolicy

    if name == "nsp" or name.startswith("nsp:"):
        return NSPPolicy.from_checkpoint(name.partition(":")[2] or "sdd")
    return SocialForcePolicy.preset(name)


def make_crowd_env(
    scene: str = "plaza",
    n_agents: int = 40,
    learned_agents: int = 8,
    background: str = "sf25",
    max_steps: int = 300,
    on_goal: str = "leave",
) -> CrowdEnv:
    """The PettingZoo crowd: ``learned_agents`` RL agents among ``n_agents`` pedestrians.

    ``on_goal="leave"``: an agent at its goal leaves the episode; ``"respawn"``: it walks on to
    a new goal (a constant set of agents, for libraries without agent masks).
    """
    torch.set_num_threads(1)  # small tensors; also keeps forked workers from hanging
    config = dataclasses.replace(
        CrowdConfig(), n_agents=n_agents, max_steps=max_steps, on_goal=on_goal
    )
    return crowd_v0.parallel_env(
        scene=scene,
        config=config,
        learned_agents=learned_agents,
        background_policy=background_policy(background),
    )


class RLCrowd(BaseParallelWrapper):
    """`CrowdEnv` made ready for RL libraries (unit actions, speed limit, picklable).

    * Actions are in ``[-1, 1]^2`` (what Gaussian policies expect), scaled to the env's
      acceleration box ``[-a_max, a_max]`` m/s^2.
    * Speed limit ``max_speed_mps`` (default ``CrowdConfig.max_desired_speed_mps``, 2.5 m/s, the
      crowd's desired-speed cap): the acceleration is reduced so that v + dt a stays within it,
      as ``CrowdNavEnv`` does. CrowdEnv itself does not limit learned agents' speed, so without
      this a policy may learn to sprint.
    * An agent alive at the step limit gets ``infos[agent]["TimeLimit.truncated"] = True``
      (SB3 then bootstraps its value instead of treating the cut as a terminal state).
    * When the episode is over (no agent left), every agent of that last step is reported
      terminated *and* truncated: SuperSuit 3.11's ``black_death_v3`` ends the episode only when
      ``terminations & truncations`` is all true (fixed upstream to ``|`` in
      Farama-Foundation/SuperSuit#265); without this it would step an env that has finished.
    * Pickling keeps only the factory, and unpickling builds a fresh env: SuperSuit's
      ``concat_vec_envs_v1`` copies the env with cloudpickle, and CrowdEnv holds pymunk (cffi)
      buffers that cannot be pickled.
    """

    def __init__(self, make_env: Callable[[], CrowdEnv], max_speed_mps: float | None = None):
        self._make_env = make_env
        self._max_speed = max_speed_mps
        super().__init__(make_env())
        crowd = self.env.unwrapped
        self.max_speed_mps = (
            crowd.config.max_desired_speed_mps if max_speed_mps is None else max_speed_mps
        )
        self.a_max = float(crowd.config.max_acceleration_mps2)
        self.dt = float(crowd.config.dt)
        self._unit = gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __getstate__(self) -> dict:
        return {"make_env": self._make_env, "max_speed_mps": self._max_speed}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["make_env"], state["max_speed_mps"])

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        self.env.action_space(agent)  # raises on unknown agents
        return self._unit

    def acceleration(self, actions: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """Unit actions -> accelerations in m/s^2 after the speed limit (the env's actions)."""
        crowd = self.env.unwrapped
        velocity = crowd.sim.state.velocity[0].double().numpy() * crowd.scene.metres_per_pixel
        out = {}
        for agent, action in actions.items():
            a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0) * self.a_max
            if self.max_speed_mps is not None and np.isfinite(self.max_speed_mps):
                v = velocity[crowd.agent_name_mapping[agent]]
                v_new = v + self.dt * a
                speed = float(np.hypot(*v_new))
                if speed > self.max_speed_mps:
                    a = (v_new * (self.max_speed_mps / speed) - v) / self.dt
                    # Back inside the box by scaling, not clipping: v + dt a stays on the
                    # segment from v to the limited velocity, so within the speed limit.
                    peak = float(np.abs(a).max())
                    if peak > self.a_max:
                        a = a * (self.a_max / peak)
            out[agent] = a.astype(np.float32)
        return out

    def step(self, actions: Mapping[str, Any]):
        obs, rewards, terms, truncs, infos = self.env.step(self.acceleration(actions))
        for agent in truncs:
            if truncs[agent] and not terms[agent]:
                infos[agent]["TimeLimit.truncated"] = True
        if not self.env.agents:  # the episode is over: tell black_death_v3 (see the docstring)
            terms = dict.fromkeys(terms, True)
            truncs = dict.fromkeys(truncs, True)
        return obs, rewards, terms, truncs, infos


def rl_crowd(max_speed_mps: float | None = None, **env_kwargs: Any) -> RLCrowd:
    """`RLCrowd` over `make_crowd_env(**env_kwargs)`."""
    return RLCrowd(functools.partial(make_crowd_env, **env_kwargs), max_speed_mps)


# -- SuperSuit -> SB3 -------------------------------------------------------------------------
def make_sb3_vec_env(make_env: Callable[[], RLCrowd], n_copies: int, seed: int | None = None):
    """black death -> one vector slot per agent -> ``n_copies`` crowds -> an SB3 ``VecEnv``.

    ``seed``: the first reset seeds the copies ``seed, seed + 1, ...``; later (automatic) resets
    continue each crowd's own random stream.
    """
    import supersuit as ss
    from stable_baselines3.common.vec_env import VecMonitor
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

    class SeededSB3VecEnv(SB3VecEnvWrapper):
        """SuperSuit's SB3 wrapper with SB3's ``seed()``: its own forwards ``seed`` to the
        gymnasium VectorEnv, which has no ``seed`` method in gymnasium 1.x (``PPO(seed=...)``
        calls it); here the seed is kept for the next reset."""

        def seed(self, seed: int | None = None) -> list[int | None]:
            self._next_seed = seed
            return [None if seed is None else seed + i for i in range(self.num_envs)]

        def reset(self, seed: int | None = None, options: dict | None = None):
            if seed is None:
                seed = self.__dict__.pop("_next_seed", None)
            observations, self.reset_infos = self.venv.reset(seed=seed, options=options)
            return observations

        def get_attr(self, attr_name: str, indices=None) -> list:
            if attr_name == "render_mode":  # SuperSuit's vector env has no get_attr
                return [self.render_mode] * self.num_envs
            return super().get_attr(attr_name, indices)

    env = ss.black_death_v3(make_env())
    venv = ss.pettingzoo_env_to_vec_env_v1(env)
    venv = ss.concat_vec_envs_v1(venv, n_copies, num_cpus=0, base_class="gymnasium")
    venv = SeededSB3VecEnv(venv)
    venv.seed(seed)
    return VecMonitor(venv)


class AgentEpisodes:
    """Per agent-episode (timestep, return, success, collided) of training, via an SB3 callback.

    With black death every agent's slot ends its episode with the crowd's; success and
    collisions are read from the env's infos (``arrived``, ``colliding``) along the way.
    """

    def __init__(self) -> None:
        self.rows: list[tuple[int, float, float, float]] = []

    def callback(self):
        from stable_baselines3.common.callbacks import BaseCallback

        rows = self.rows

        class _Callback(BaseCallback):
            def _on_training_start(self) -> None:
                n = self.training_env.num_envs
                self.arrived = np.zeros(n, bool)
                self.collided = np.zeros(n, bool)

            def _on_step(self) -> bool:
                infos, dones = self.locals["infos"], self.locals["dones"]
                for i, (info, done) in enumerate(zip(infos, dones, strict=True)):
                    self.arrived[i] |= bool(info.get("arrived", False))
                    self.collided[i] |= bool(info.get("colliding", False))
                    if done:
                        ret = float(info["episode"]["r"]) if "episode" in info else np.nan
                        rows.append(
                            (
                                self.num_timesteps,
                                ret,
                                float(self.arrived[i]),
                                float(self.collided[i]),
                            )
                        )
                        self.arrived[i] = self.collided[i] = False
                return True

        return _Callback()

    def plot(self, path: Path, title: str) -> None:
        from nsp_env.experiments.plots import plot_learning_curve

        plot_learning_curve(
            self.rows,
            path,
            title,
            episode_label="agent-episode",
            contact_label="any contact",
            x_label="timesteps (agent transitions)",
            max_window=100,
        )


def train_ppo(
    make_env: Callable[[], RLCrowd],
    timesteps: int,
    n_copies: int = 2,
    seed: int = 0,
    n_steps: int = 256,
    episodes: AgentEpisodes | None = None,
):
    """SB3 PPO with one ``MlpPolicy`` shared by all agents; returns (model, VecNormalize)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    venv = make_sb3_vec_env(make_env, n_copies, seed)
    venv = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=0.99)
    n_steps = int(max(8, min(n_steps, timesteps // venv.num_envs)))
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=n_steps,
        batch_size=min(256, n_steps * venv.num_envs),
        n_epochs=10,
        learning_rate=3e-4,
        gamma=0.99,
        gae_lambda=0.95,
        ent_coef=0.0,
        policy_kwargs={"net_arch": [128, 128]},
        seed=seed,
        device="cpu",
        verbose=0,
    )
    model.learn(total_timesteps=timesteps, callback=episodes.callback() if episodes else None)
    venv.training = False
    return model, venv


def ppo_actor(model, venv, deterministic: bool = True) -> Actor:
    """The trained shared policy's actions for every live agent: the Gaussian's mean
    (``deterministic``) or a sample (from torch's global generator, as SB3 does)."""

    def act(observations: Mapping[str, np.ndarray], env: RLCrowd) -> dict[str, np.ndarray]:
        agents = list(observations)
        if not agents:
            return {}
        obs = venv.normalize_obs(np.stack([observations[a] for a in agents]))
        actions, _ = model.predict(obs, deterministic=deterministic)
        return dict(zip(agents, actions, strict=True))

    return act


# -- evaluation -------------------------------------------------------------------------------
def evaluate(env: RLCrowd, actor: Callable[[], Actor], seeds: Sequence[int]) -> dict:
    """Per agent-episode success, contacts, time to goal over ``seeds`` (one episode each).

    ``actor()`` gives a fresh actor per episode. Success: the agent reached its goal before the
    step limit; collision: its disc touched another at any step while it was in the scene.
    """
    success, contact_steps, times = [], [], []
    dt = env.dt
    for seed in seeds:
        observations, _ = env.reset(seed=seed)
        act = actor()
        agents = list(env.agents)
        arrived_at: dict[str, float] = {}
        contact = dict.fromkeys(agents, 0)
        step = 0
        while env.agents:
            live = {a: observations[a] for a in env.agents}
            observations, _, _, _, infos = env.step(act(live, env))
            step += 1
            for agent, info in infos.items():
                contact[agent] += int(info["colliding"])
                if info["arrived"]:
                    arrived_at[agent] = step * dt
        for agent in agents:
            success.append(agent in arrived_at)
            contact_steps.append(contact[agent])
        times.extend(arrived_at.values())
    return summarise(success, contact_steps, times, len(seeds))


def summarise(success: list, contact_steps: list, times: list, episodes: int) -> dict:
    """Rates over agent-episodes; ``contact_steps``: steps in contact of each agent-episode."""
    contact = np.asarray(contact_steps, dtype=float)
    return {
        "episodes": episodes,
        "agent_episodes": len(success),
        "success_rate": float(np.mean(success)) if success else 0.0,
        "collision_rate": float(np.mean(contact > 0)) if contact.size else 0.0,
        "mean_contact_steps": float(contact.mean()) if contact.size else 0.0,
        "mean_time_to_goal_s": float(np.mean(times)) if times else None,
    }


def markdown_table(results: Mapping[str, dict | None]) -> str:
    lines = [
        "| agents | agent-episodes | success rate | collision rate | mean time to goal (s) "
        "| steps in contact |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name, r in results.items():
        if r is None:
            lines.append(f"| {name} | n/a | n/a | n/a | n/a | n/a |")
            continue
        ttg = "-" if r["mean_time_to_goal_s"] is None else f"{r['mean_time_to_goal_s']:.1f}"
        lines.append(
            f"| {name} | {r['agent_episodes']} | {r['success_rate']:.2f} | "
            f"{r['collision_rate']:.2f} | {ttg} | {r['mean_contact_steps']:.1f} |"
        )
    return "\n".join(lines)


# -- command line -----------------------------------------------------------------------------
#: The budget of ``--smoke``: every code path once, in seconds.
SMOKE = {"timesteps": 256, "eval_episodes": 1, "n_agents": 12, "learned_agents": 4, "max_steps": 30}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--timesteps", type=int, default=50_000, help="PPO timesteps (agent steps)")
    p.add_argument("--eval-episodes", type=int, default=5, help="evaluation episodes")
    p.add_argument("--out", type=Path, default=Path("sb3_supersuit"), help="output folder")
    p.add_argument("--scene", default="plaza", help="scene (default: plaza)")
    p.add_argument("--n-agents", type=int, default=40, help="pedestrians in the crowd")
    p.add_argument("--learned-agents", type=int, default=8, help="of them, trained by PPO")
    p.add_argument("--background", default=None, help="nsp, sf25, sf50 (default: nsp if shipped)")
    p.add_argument("--max-steps", type=int, default=200, help="episode limit, steps of 0.4 s")
    p.add_argument("--n-copies", type=int, default=2, help="crowd copies (concat_vec_envs_v1)")
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--eval-seed", type=int, default=10_000, help="first evaluation seed")
    return parse_with_smoke(p, argv, SMOKE)


class SharedPPORun(NamedTuple):
    """What `train_shared_ppo` produced (the examples evaluate and report from it)."""

    env_kwargs: dict
    make_env: Callable
    model: object
    venv: object
    episodes: AgentEpisodes
    start: float
    train_s: float


def train_shared_ppo(args: argparse.Namespace, title: str) -> SharedPPORun:
    """Train one PPO policy shared by the learned agents from the parsed options; saves the
    model, the observation normaliser and the learning curve into ``args.out``."""
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    args.background = args.background or default_background()
    print(f"background crowd model: {args.background}")
    env_kwargs = {
        "scene": args.scene,
        "n_agents": args.n_agents,
        "learned_agents": args.learned_agents,
        "background": args.background,
        "max_steps": args.max_steps,
    }
    make_env = functools.partial(rl_crowd, **env_kwargs)
    start = time.perf_counter()
    episodes = AgentEpisodes()
    model, venv = train_ppo(make_env, args.timesteps, args.n_copies, args.seed, episodes=episodes)
    train_s = time.perf_counter() - start
    model.save(args.out / "ppo_shared.zip")
    venv.save(str(args.out / "vecnormalize.pkl"))
    episodes.plot(
        args.out / "learning_curve.png",
        f"{title}, shared by {args.learned_agents} of {args.n_agents} on "
        f"{args.scene} (background {args.background}), {args.timesteps} timesteps",
    )
    return SharedPPORun(env_kwargs, make_env, model, venv, episodes, start, train_s)


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    run = train_shared_ppo(args, "SB3 PPO via SuperSuit")
    make_env, model, venv = run.make_env, run.model, run.venv
    episodes, train_s = run.episodes, run.train_s
    seeds = list(range(args.eval_seed, args.eval_seed + args.eval_episodes))
    actor = ppo_actor(model, venv)
    results = {"PPO (shared)": evaluate(make_env(), lambda: actor, seeds)}
    print(markdown_table(results))
    summary = {
        "settings": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "train_seconds": train_s,
        "training_agent_episodes": len(episodes.rows),
        "eval_seeds": seeds,
        "results": results,
    }
    (args.out / "results.json").write_text(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
