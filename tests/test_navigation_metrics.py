"""Social navigation metrics (nsp_env.metrics.navigation): hand-checkable numbers, a batched vs
naive per-episode reference on random episodes, and the CrowdNav episode-end hook."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nsp_env.metrics import navigation as nav
from nsp_env.metrics.episode import METRIC_NAMES

T = torch.tensor


def _line(points, valid=None):
    """[1, T, 2] positions and [1, T] valid from a list of (x, y)."""
    p = T([points], dtype=torch.float64)
    v = torch.ones(p.shape[:2], dtype=torch.bool) if valid is None else T([valid])
    return p, v


# -- analytic ------------------------------------------------------------------------------
def test_path_length_stops_at_the_episode_end():
    p, v = _line([(0, 0), (3, 4), (3, 4), (100, 100)], [True, True, True, False])
    assert nav.path_length(p, v).item() == pytest.approx(5.0)
    assert nav.episode_steps(v).item() == 2


def test_shortest_path_and_spl():
    start, goal = T([[0.0, 0.0]]), T([[6.0, 8.0]])
    shortest = nav.straight_line_shortest_path(start, goal, goal_radius=0.5)
    assert shortest.item() == pytest.approx(9.5)  # to the goal disc's edge
    success = T([True, False, True])
    got = nav.spl(success, T([9.5, 9.5, 0.0]), T([19.0, 9.5, 0.0]))
    assert got.tolist() == pytest.approx([0.5, 0.0, 1.0])  # half as direct; failed; at goal


def test_time_to_goal_is_steps_times_dt_or_nan():
    valid = torch.ones(2, 11, dtype=torch.bool)
    valid[1, 6:] = False
    got = nav.time_to_goal(T([True, False]), valid, dt=0.4)
    assert got[0].item() == pytest.approx(4.0) and math.isnan(got[1].item())


def test_stalled_time_counts_slow_steps():
    p, v = _line([(0, 0), (1, 0), (2, 0), (3, 0), (3, 0), (3.01, 0)])
    # steps of 1 m / 0.4 s = 2.5 m/s, then 0 and 0.025 m/s: two stalled steps of 0.4 s
    assert nav.stalled_time(p, v, dt=0.4, stall_speed=0.1).item() == pytest.approx(0.8)


def test_motion_of_constant_acceleration():
    # p(t) = a t^2 / 2 with a = 2 m/s^2, dt = 0.5 s: differences give |a| = 2 and zero jerk.
    t = torch.arange(6, dtype=torch.float64) * 0.5
    p = torch.stack([t**2, torch.zeros_like(t)], -1)[None]
    m = nav.motion_statistics(p, torch.ones(1, 6, dtype=torch.bool), dt=0.5)
    # speeds over the 5 steps: (t_{k+1}^2 - t_k^2) / 0.5 = 0.5, 1.5, 2.5, 3.5, 4.5
    assert m["speed"].item() == pytest.approx(2.5)
    assert m["speed_max"].item() == pytest.approx(4.5)
    assert m["acceleration"].item() == pytest.approx(2.0)
    assert m["jerk"].item() == pytest.approx(0.0, abs=1e-9)
    short = nav.motion_statistics(p[:, :3], torch.ones(1, 3, dtype=torch.bool), dt=0.5)
    assert math.isnan(short["jerk"].item())  # two steps: no jerk defined


def test_time_to_collision_between_discs():
    dp = T([[10.0, 0.0], [10.0, 0.0], [10.0, 3.0], [10.0, 0.6], [0.5, 0.0], [10.0, 0.0]])
    dv = T([[-2.0, 0.0], [2.0, 0.0], [-1.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    got = nav.time_to_collision(dp, dv, 1.0).tolist()
    # head-on: (10 - 1) / 2; apart; passes 3 m wide; 0.6 m off: (10 - t)^2 + 0.36 = 1;
    # already overlapping; not moving
    assert got == pytest.approx([4.5, math.inf, math.inf, 9.2, 0.0, math.inf])


def test_distances_personal_space_and_clearance():
    robot = T([[[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]])
    human = T([[[[1.0, 0.0]], [[0.6, 0.0]], [[0.1, 0.0]]]])
    present = torch.ones(1, 3, 1, dtype=torch.bool)
    valid = T([[True, True, False]])  # the 0.1 m frame is after the episode
    d = nav.human_distances(robot, human, present)
    assert nav.minimum_distance(d, valid).item() == pytest.approx(0.6)
    # gaps to a 0.2 m + 0.2 m pair: 0.6 m (kept), 0.2 m (intrusion of the 0.5 m space)
    assert nav.personal_space_compliance(d, valid, 0.4).item() == pytest.approx(0.5)
    absent = nav.human_distances(robot, human, torch.zeros_like(present))
    assert nav.minimum_distance(absent, valid).item() == math.inf
    obstacle = T([[1.0, 0.5, 0.3]])
    assert nav.clearance(obstacle, valid, T([0.2])).item() == pytest.approx(0.3)
    hit = nav.obstacle_contacts(obstacle, T([0.4]), tolerance=0.05)
    assert hit.tolist() == [[False, False, True]]


def test_outcomes():
    dist = T([[5.0, 4.0, 3.9, 3.8, 3.7], [5.0, 4.0, 3.0, 2.0, 1.0]])
    valid = torch.ones(2, 5, dtype=torch.bool)
    # window 2 steps: 4.0 -> 3.8 improves by 0.2 < 0.5 in the first; 1 m per step in the second
    got = nav.failure_to_progress(dist, valid, T([False, False]), dt=1.0, window_s=2.0)
    assert got.tolist() == [True, False]
    assert not nav.failure_to_progress(dist, valid, T([True, True]), 1.0, 2.0).any()
    assert nav.timeout(T([True, False, False]), T([False, True, False])).tolist() == [
        False,
        True,
        False,
    ]
    contact = T([[False, True, True, False, True]])
    assert nav.contact_steps(contact, T([[True, True, True, True, False]])).item() == 2


def test_bad_valid_mask_is_refused():
    p, _ = _line([(0, 0), (1, 0)])
    with pytest.raises(ValueError, match="valid must be a bool tensor of shape"):
        nav.path_length(p, torch.ones(1, 3, dtype=torch.bool))


# -- batched vs naive ----------------------------------------------------------------------
def _naive_ttc(dp, dv, reach):
    c = dp @ dp - reach**2
    if c <= 0:
        return 0.0
    a, b = dv @ dv, dp @ dv
    if a == 0 or b >= 0 or b * b - a * c < 0:
        return math.inf
    return (-b - math.sqrt(b * b - a * c)) / a


def test_batched_equals_naive_reference():
    g = np.random.default_rng(0)
    b, t, h, dt = 6, 30, 4, 0.4
    pos = np.cumsum(g.normal(0, 0.5, (b, t, 2)), 1)
    vel = g.normal(0, 1, (b, t, 2))
    hpos = pos[:, :, None] + g.normal(0, 4, (b, t, h, 2))
    hvel = g.normal(0, 1, (b, t, h, 2))
    present = g.random((b, t, h)) > 0.2
    lengths = g.integers(1, t + 1, b)
    valid = np.arange(t)[None] < lengths[:, None]
    obstacle = g.uniform(0, 2, (b, t))
    reach = g.uniform(0.3, 0.6, (b, h))
    goal = g.normal(0, 5, (b, 2))
    success = g.random(b) > 0.5
    tt = {k: torch.from_numpy(v) for k, v in locals().items() if isinstance(v, np.ndarray)}

    d = nav.human_distances(tt["pos"], tt["hpos"], tt["present"])
    got = {
        "length": nav.path_length(tt["pos"], tt["valid"]),
        "stalled": nav.stalled_time(tt["pos"], tt["valid"], dt, stall_speed=1.0),
        "speed": nav.motion_statistics(tt["pos"], tt["valid"], dt)["speed"],
        "acc": nav.motion_statistics(tt["pos"], tt["valid"], dt)["acceleration"],
        "jerk": nav.motion_statistics(tt["pos"], tt["valid"], dt)["jerk"],
        "spl": nav.spl(
            tt["success"],
            nav.straight_line_shortest_path(tt["pos"][:, 0], tt["goal"], 0.5),
            nav.path_length(tt["pos"], tt["valid"]),
        ),
        "ttg": nav.time_to_goal(tt["success"], tt["valid"], dt),
        "contacts": nav.contact_steps(tt["present"][:, :, 0], tt["valid"]),
        "mind": nav.minimum_distance(d, tt["valid"]),
        "psc": nav.personal_space_compliance(d, tt["valid"], tt["reach"]),
        "clear": nav.clearance(tt["obstacle"], tt["valid"], 0.25),
        "ttc": nav.minimum_time_to_collision(
            tt["pos"], tt["vel"], tt["hpos"], tt["hvel"], tt["present"], tt["valid"], tt["reach"]
        ),
        "ftp": nav.failure_to_progress(
            torch.linalg.vector_norm(tt["goal"][:, None] - tt["pos"], dim=-1),
            tt["valid"],
            tt["success"],
            dt,
            window_s=2.0,
            min_progress=1.0,
        ),
    }
    for i in range(b):
        n = lengths[i]
        p = pos[i, :n]
        steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
        speeds = steps / dt
        acc = [np.linalg.norm((p[k + 2] - 2 * p[k + 1] + p[k]) / dt**2) for k in range(n - 2)]
        jerk = [
            np.linalg.norm((p[k + 3] - 3 * p[k + 2] + 3 * p[k + 1] - p[k]) / dt**3)
            for k in range(n - 3)
        ]
        shortest = max(np.linalg.norm(goal[i] - p[0]) - 0.5, 0.0)
        spl = success[i] * shortest / max(steps.sum(), shortest) if shortest > 0 else success[i]
        dists, kept, ttcs = [], 0, []
        for k in range(n):
            frame_ok = True
            for j in range(h):
                if not present[i, k, j]:
                    continue
                dk = float(np.linalg.norm(hpos[i, k, j] - pos[i, k]))
                dists.append(dk)
                frame_ok &= dk - reach[i, j] >= 0.5
                ttcs.append(
                    _naive_ttc(hpos[i, k, j] - pos[i, k], hvel[i, k, j] - vel[i, k], reach[i, j])
                )
            kept += frame_ok
        best = np.minimum.accumulate(np.linalg.norm(goal[i] - p, axis=1))
        w = 5  # 2 s / 0.4 s
        stuck = any(best[k] - best[k + w] < 1.0 for k in range(n - w))
        assert got["length"][i].item() == pytest.approx(steps.sum())
        assert got["stalled"][i].item() == pytest.approx(dt * (speeds < 1.0).sum())
        if n > 1:
            assert got["speed"][i].item() == pytest.approx(speeds.mean())
        else:
            assert math.isnan(got["speed"][i].item())
        if n > 2:
            assert got["acc"][i].item() == pytest.approx(np.mean(acc))
        if n > 3:
            assert got["jerk"][i].item() == pytest.approx(np.mean(jerk))
        assert got["spl"][i].item() == pytest.approx(float(spl))
        ttg = (n - 1) * dt if success[i] else math.nan
        assert got["ttg"][i].item() == pytest.approx(ttg, nan_ok=True)
        assert got["contacts"][i].item() == present[i, :n, 0].sum()
        assert got["mind"][i].item() == pytest.approx(min(dists, default=math.inf))
        assert got["psc"][i].item() == pytest.approx(kept / n)
        assert got["clear"][i].item() == pytest.approx(obstacle[i, :n].min() - 0.25)
        assert got["ttc"][i].item() == pytest.approx(min(ttcs, default=math.inf))
        assert bool(got["ftp"][i]) == (stuck and not success[i])


# -- the CrowdNav hook ---------------------------------------------------------------------
def _run_episode(env, seed, act):
    env.reset(seed=seed)
    nearest = math.inf  # over the frames after each step
    while True:
        _, _, terminated, truncated, info = env.step(act(env))
        nearest = min(nearest, info["min_distance"])
        if terminated or truncated:
            return info, nearest, truncated


def _towards_goal(env):
    s = env.sim.state
    to_goal = (s.goal[0, 0] - s.position[0, 0]).double().numpy()
    want = 2.5 * to_goal / max(np.linalg.norm(to_goal), 1e-9)
    v = s.velocity[0, 0].double().numpy() * env.scene.metres_per_pixel
    return np.clip((want - v) / 0.4, -5, 5).astype(np.float32)


def test_crowdnav_puts_the_metrics_in_the_last_info():
    from nsp_env.env.crowdnav import CrowdNavEnv

    env = CrowdNavEnv(scene="corridor", n_background=12, background_policy="sf25", max_steps=60)
    for seed, act in ((3, _towards_goal), (4, lambda e: np.zeros(2, np.float32))):
        info, nearest, truncated = _run_episode(env, seed, act)
        m = info["episode_metrics"]
        assert tuple(m) == METRIC_NAMES
        assert m["success"] == float(info["is_success"])
        assert m["human_collision_steps"] == info["collision_count"]
        assert m["steps"] * 0.4 == pytest.approx(info["elapsed"])
        assert m["min_human_distance_m"] == pytest.approx(nearest, rel=1e-5)
        assert m["timeout"] == float(truncated and not info["is_success"])
        assert m["clearance_m"] > -0.02  # solid walls
        if info["is_success"]:
            assert m["time_to_goal_s"] == pytest.approx(info["time_to_goal"])
            assert 0 < m["spl"] <= 1
        else:
            assert math.isnan(m["time_to_goal_s"]) and m["spl"] == 0
    # step-wise infos carry no metrics, only the last one
    env.reset(seed=5)
    _, _, terminated, truncated, info = env.step(np.zeros(2, np.float32))
    assert "episode_metrics" not in info or terminated or truncated


def test_recorder_is_batched_with_per_environment_ends():
    from nsp_env.env import CrowdConfig, CrowdSimulator
    from nsp_env.metrics.recorder import EpisodeRecorder
    from nsp_env.scenes import load_scene

    sim = CrowdSimulator(load_scene("corridor"), CrowdConfig(n_agents=5, on_goal="respawn"), 2)
    sim.reset(seed=1)
    recorder = EpisodeRecorder(slot=0)
    recorder.start(sim)
    path = [[sim.state.position[b, 0].double() * sim.metres_per_pixel] for b in range(2)]
    for step in range(1, 7):
        outcome = sim.step()
        recorder.record(sim, outcome.colliding, done=torch.tensor([step == 3, step == 6]))
        for b, last in enumerate((3, 6)):
            if step <= last:
                path[b].append(sim.state.position[b, 0].double() * sim.metres_per_pixel)
    rows = recorder.finish(torch.tensor([False, False]), torch.tensor([True, True]))
    assert [r["steps"] for r in rows] == [3, 6]
    for b in range(2):
        p = torch.stack(path[b])
        assert rows[b]["path_length_m"] == pytest.approx(float((p[1:] - p[:-1]).norm(dim=-1).sum()))
