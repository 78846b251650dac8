"""Determinism on CPU: the same seed gives bit-identical trajectories, across fresh envs, reused
envs, ``copy.deepcopy`` and ``pickle`` of a running episode, for the PettingZoo env (shipped NSP
and social-force crowds) and for the simulator with NSP's stochastic CVAE alpha."""

from __future__ import annotations

import copy
import dataclasses
import pickle

import numpy as np
import pytest
import torch

from nsp_env import crowd_v0
from nsp_env.env import CrowdConfig, CrowdSimulator
from nsp_env.physics.contacts import ContactDetector
from nsp_env.routes import RouteConfig
from nsp_env.scenes import load_scene

N_AGENTS = 12
LEARNED = 4
STEPS = 16
# Respawn: arrivals draw new goals from the env's generator mid-episode, so the generator's state
# is part of what must survive a copy.
CONFIG = CrowdConfig(n_agents=N_AGENTS, on_goal="respawn", max_steps=10_000)
CROWDS = ["default", "sf25"]


def make_env(crowd: str):
    kwargs = {} if crowd == "default" else {"crowd_model": crowd}
    return crowd_v0.parallel_env(
        scene="plaza", n_agents=N_AGENTS, learned_agents=LEARNED, config=CONFIG, **kwargs
    )


def actions_for(env, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Random actions in (and at the edges of) the action space, from a seeded numpy stream."""
    out = {}
    for agent in env.agents:
        space = env.action_space(agent)
        a = rng.uniform(space.low, space.high).astype(np.float32)
        if rng.random() < 0.2:
            a = np.where(rng.random(2) < 0.5, space.low, space.high).astype(np.float32)
        out[agent] = a
    return out


def run(env, steps: int, action_seed: int) -> list:
    """``steps`` steps with seeded random actions; a flat record of everything observable."""
    rng = np.random.default_rng(action_seed)
    record = []
    for _ in range(steps):
        obs, rew, term, trunc, _info = env.step(actions_for(env, rng))
        record.append(
            (
                {a: o.copy() for a, o in obs.items()},
                dict(rew),
                dict(term),
                dict(trunc),
                env.state().copy(),
            )
        )
    return record


def assert_identical(a: list, b: list) -> None:
    assert len(a) == len(b)
    for step, (ra, rb) in enumerate(zip(a, b, strict=True)):
        obs_a, rew_a, term_a, trunc_a, state_a = ra
        obs_b, rew_b, term_b, trunc_b, state_b = rb
        assert obs_a.keys() == obs_b.keys(), step
        for agent in obs_a:
            assert np.array_equal(obs_a[agent], obs_b[agent]), (step, agent)
        assert rew_a == rew_b, step  # exact float equality
        assert term_a == term_b and trunc_a == trunc_b, step
        assert np.array_equal(state_a, state_b), step


def reset_obs(env, seed: int) -> dict:
    obs, _ = env.reset(seed=seed)
    return {a: o.copy() for a, o in obs.items()}


@pytest.fixture(scope="module", params=CROWDS)
def crowd(request) -> str:
    return request.param


def test_sf25_by_name_is_the_social_force(crowd: str) -> None:
    env = make_env(crowd)
    name = type(env.sim.crowd_model).__name__
    assert name == ("FixedParameters" if crowd == "sf25" else "NSPCrowdModel")


def test_two_fresh_envs_same_seed(crowd: str) -> None:
    a, b = make_env(crowd), make_env(crowd)
    oa, ob = reset_obs(a, 7), reset_obs(b, 7)
    assert all(np.array_equal(oa[k], ob[k]) for k in oa)
    assert_identical(run(a, STEPS, 1), run(b, STEPS, 1))


def test_reset_seed_on_reused_env(crowd: str) -> None:
    fresh = make_env(crowd)
    reset_obs(fresh, 7)
    want = run(fresh, STEPS, 1)
    reused = make_env(crowd)
    reset_obs(reused, 3)  # a different episode first, stepped with other actions
    run(reused, STEPS + 5, 2)
    reset_obs(reused, 7)
    assert_identical(run(reused, STEPS, 1), want)


@pytest.mark.parametrize(
    ("crowd_name", "how"),
    [
        ("default", "deepcopy"),
        ("default", "pickle"),
        ("sf25", "deepcopy"),
        ("sf25", "pickle"),
    ],
)
def test_copy_mid_episode_continues_identically(crowd_name: str, how: str) -> None:
    crowd = crowd_name
    env = make_env(crowd)
    reset_obs(env, 11)
    run(env, 9, 5)
    clone = copy.deepcopy(env) if how == "deepcopy" else pickle.loads(pickle.dumps(env))
    assert clone.sim.contacts is not env.sim.contacts
    assert_identical(run(clone, STEPS, 6), run(env, STEPS, 6))
    # The generators travelled too: a seedless reset continues both streams alike.
    assert_identical(
        [(reset_obs(clone, None), {}, {}, {}, clone.state())],
        [(reset_obs(env, None), {}, {}, {}, env.state())],
    )


def test_rgb_array_env_pickles_and_renders_again() -> None:
    env = crowd_v0.parallel_env(
        scene="crossing", n_agents=6, config=CONFIG, crowd_model="sf25", render_mode="rgb_array"
    )
    env.reset(seed=0)
    frame = env.render()
    clone = pickle.loads(pickle.dumps(env))
    assert np.array_equal(clone.render(), frame)
    env.close()
    clone.close()


# -- the simulator with NSP's stochastic CVAE alpha ----------------------------------------------


def make_stochastic_sim() -> CrowdSimulator:
    from policies.nsp import NSPPolicy

    policy = NSPPolicy.from_checkpoint("sdd", stochastic=True)
    scene = load_scene("plaza")
    config = CrowdConfig(n_agents=N_AGENTS, on_goal="respawn", max_steps=10_000)
    cap = config.max_desired_speed_mps / scene.metres_per_pixel
    return CrowdSimulator(
        scene,
        config,
        force_config=policy.force_config(max_desired_speed=cap),
        background_policy=policy,
    )


def sim_run(sim: CrowdSimulator, steps: int) -> list[tuple[torch.Tensor, ...]]:
    out = []
    for _ in range(steps):
        o = sim.step()
        s = sim.state
        out.append((s.position.clone(), s.velocity.clone(), s.goal.clone(), o.reward.clone()))
    return out


def assert_same_tensors(a, b) -> None:
    for step, (ta, tb) in enumerate(zip(a, b, strict=True)):
        for x, y in zip(ta, tb, strict=True):
            assert torch.equal(x, y), step


def test_stochastic_nsp_simulator_is_seeded_and_copyable() -> None:
    a, b = make_stochastic_sim(), make_stochastic_sim()
    a.reset(seed=5)
    b.reset(seed=5)
    first = sim_run(a, STEPS)
    assert_same_tensors(first, sim_run(b, STEPS))
    # The alpha really is random: another seed gives another trajectory.
    b.reset(seed=6)
    assert not torch.equal(sim_run(b, STEPS)[-1][0], first[-1][0])
    # Reused simulator, reset with the first seed.
    b.reset(seed=5)
    assert_same_tensors(sim_run(b, STEPS), first)


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_stochastic_nsp_simulator_copy_mid_episode(how: str) -> None:
    sim = make_stochastic_sim()
    sim.reset(seed=9)
    sim_run(sim, 7)
    clone = copy.deepcopy(sim) if how == "deepcopy" else pickle.loads(pickle.dumps(sim))
    # The policy draws alpha from the simulator's generator; the copy must keep them one.
    assert clone.background_policy.generator is clone.generator
    assert clone.generator is not sim.generator
    assert_same_tensors(sim_run(clone, STEPS), sim_run(sim, STEPS))


# -- the contact detector on its own ------------------------------------------------------------


@pytest.mark.parametrize("mode", ["sense", "resolve"])
def test_contact_detector_round_trip(mode: str) -> None:
    """SENSE (the env default) continues bit for bit after pickling; RESOLVE to tolerance."""
    g = torch.Generator().manual_seed(0)
    b, n = 2, 30
    radii = 5.0 + torch.rand(b, n, generator=g, dtype=torch.float64)
    det = ContactDetector(b, n, radii, mode, iterations=7, slop_px=0.2, correction=0.5)
    alive = torch.rand(b, n, generator=g) < 0.9
    pos = 100 * torch.rand(b, n, 2, generator=g, dtype=torch.float64)
    vel = torch.randn(b, n, 2, generator=g, dtype=torch.float64)
    if mode == "sense":
        det.detect(pos, alive)
    else:
        det.resolve(pos, pos + 0.4 * vel, vel, alive, 0.4)
    clone = pickle.loads(pickle.dumps(det))
    assert clone.mode == det.mode and torch.equal(clone.radius_px, det.radius_px)
    assert clone.spaces[0].iterations == 7 and clone.spaces[0].collision_slop == 0.2
    for e in range(b):
        assert np.array_equal(clone._read_bodies(e), det._read_bodies(e))
    for _ in range(5):
        pos = pos + 0.4 * vel
        if mode == "sense":
            assert torch.equal(clone.detect(pos, alive), det.detect(pos, alive))
        else:
            pa, va, ca = det.resolve(pos, pos + 0.4 * vel, vel, alive, 0.4)
            pb, vb, cb = clone.resolve(pos, pos + 0.4 * vel, vel, alive, 0.4)
            # pymunk's warm-start impulses do not travel (ContactDetector.__getstate__): RESOLVE
            # agrees to the solver's tolerance, not bit for bit.
            assert torch.equal(ca, cb)
            torch.testing.assert_close(pa, pb, rtol=0, atol=0.05)
            torch.testing.assert_close(va, vb, rtol=0, atol=0.5)


def test_bfloat16_networks_are_seeded_and_stay_near_float32() -> None:
    """The opt-in bf16 products keep episodes reproducible and close to the float32 crowd."""

    def episode(precision: str) -> list:
        # Straight-line goals: a route's sub-goal sits on a 0.2 m grid, so a millimetre of
        # rounding can pick the next cell and move an agent by centimetres more (0.18 m here).
        config = dataclasses.replace(
            CONFIG, network_precision=precision, routes=RouteConfig(mode="straight")
        )
        env = crowd_v0.parallel_env(
            scene="plaza", n_agents=N_AGENTS, learned_agents=LEARNED, config=config
        )
        env.reset(seed=7)
        return run(env, STEPS, 1)

    fast = episode("bfloat16")
    assert_identical(fast, episode("bfloat16"))
    # state() is in metres: over 16 steps (6.4 s) bf16 rounding moves agents by millimetres to
    # centimetres (measured 1.2 cm), not by the decimetres a different decision would; and it
    # does move them (the option takes effect).
    drift = float(np.abs(fast[-1][-1] - episode("float32")[-1][-1]).max())
    assert 0 < drift < 0.1, drift
