"""The goal-sampler package `nsp_env.goals`: terrain patches against a naive reference, walkable
lookups, heading frames, the sampler's contract and rotation equivariance, checkpoints and the
resumable training stage. Tiny synthetic scenes and windows only (no dataset needed)."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

import nsp_env.goals.training as goal_training
from nsp_env.datasets.windows import WindowBatch
from nsp_env.goals.checkpoint import SCHEMA_VERSION, load_endpoint_cvae, save_endpoint_cvae
from nsp_env.goals.condense import CANDIDATE_FACTOR
from nsp_env.goals.endpoint_cvae import FORMAT, EndpointCVAE, EndpointCVAEConfig
from nsp_env.goals.sampler import (
    GoalSampler,
    best_of_k_goal_error,
    heading_frames,
    own_frame,
)
from nsp_env.goals.terrain_patches import PATCH_CHANNELS, TerrainPatches
from nsp_env.goals.training import SIGMA_GRID, GoalTrainConfig, train_goal_sampler
from nsp_env.goals.walkable import WalkableLookup, prefer_walkable
from nsp_env.models.checkpoint import CheckpointError, save_nsp
from nsp_env.models.config import NSPConfig
from nsp_env.models.networks import NSPModel
from nsp_env.scenes.scene import LabelSpec, Scene, Terrain

torch.set_num_threads(1)

FREE, WALL, LAWN = 0, 1, 2
LABELS = {
    FREE: LabelSpec(FREE, "floor", Terrain.FREE, (200, 200, 200)),
    WALL: LabelSpec(WALL, "wall", Terrain.OBSTACLE, (0, 0, 0)),
    LAWN: LabelSpec(LAWN, "lawn", Terrain.WEAK, (0, 160, 0)),
}

#: A small endpoint CVAE, quick on one CPU thread.
SMALL = EndpointCVAEConfig(
    hidden_dim=32, latent_dim=4, patch_cells=8, cell_px=8.0, length_scale_px=20.0
)

# 90-degree rotations and the mirror y -> -y (local -> map), exact in floating point.
ROT0 = ((1.0, 0.0), (0.0, 1.0))
ROT90 = ((0.0, -1.0), (1.0, 0.0))  # local +x -> map +y
ROT180 = ((-1.0, 0.0), (0.0, -1.0))
ROT270 = ((0.0, 1.0), (-1.0, 0.0))
MIRROR = ((1.0, 0.0), (0.0, -1.0))


def make_scene(labels: np.ndarray, name: str = "toy") -> Scene:
    labels = np.ascontiguousarray(labels, dtype=np.uint8)
    ones = np.ones(labels.shape, bool)
    return Scene(name, labels, LABELS, 0.04, spawn_mask=ones, goal_mask=ones)


def random_scene(h: int, w: int, seed: int, name: str = "random") -> Scene:
    g = np.random.default_rng(seed)
    return make_scene(g.choice([FREE, WALL, LAWN], size=(h, w), p=[0.5, 0.25, 0.25]), name)


def new_cvae(seed: int = 0, config: EndpointCVAEConfig = SMALL) -> EndpointCVAE:
    torch.manual_seed(seed)
    return EndpointCVAE(config).eval()


def straight_history(start, step, n: int = 8) -> torch.Tensor:
    """``[n, 2]`` positions start + t * step (float32)."""
    t = torch.arange(n, dtype=torch.float32)[:, None]
    return torch.tensor(start, dtype=torch.float32) + t * torch.tensor(step, dtype=torch.float32)


# -- terrain patches -----------------------------------------------------------------------------


def reference_patch(scene: Scene, cell_px: int, size: int, centre, frame) -> np.ndarray:
    """``[3, size, size]`` patch, cell by cell straight from the full-resolution masks.

    Row r, column c shows the coarse cell (grid aligned at pixel 0, ``cell_px`` wide) holding
    the point ``centre + frame @ ((c - m) cell_px, (r - m) cell_px)``, m = (size - 1) / 2: the
    fractions of obstacle / weak pixels and of pixels beyond the map edge among its
    cell_px^2 pixels, where off-map pixels count as obstacle too (the map edge is a wall, as
    in the physics); a cell wholly beyond the map's padded grid is [1, 0, 1]."""
    h, w = scene.height, scene.width
    gh, gw = -(-h // cell_px), -(-w // cell_px)
    obstacle, weak = scene.obstacle_mask, scene.weak_mask
    frame = np.asarray(frame, dtype=np.float64)
    m = (size - 1) / 2
    out = np.zeros((PATCH_CHANNELS, size, size))
    for r in range(size):
        for c in range(size):
            offset = np.array([(c - m) * cell_px, (r - m) * cell_px])
            px, py = np.asarray(centre, dtype=np.float64) + frame @ offset
            col, row = int(np.floor(px)) // cell_px, int(np.floor(py)) // cell_px
            if not (0 <= col < gw and 0 <= row < gh):
                out[:, r, c] = (1.0, 0.0, 1.0)
                continue
            n_obs = n_weak = n_out = 0
            for y in range(row * cell_px, (row + 1) * cell_px):
                for x in range(col * cell_px, (col + 1) * cell_px):
                    if x >= w or y >= h:
                        n_out += 1
                        n_obs += 1
                    else:
                        n_obs += bool(obstacle[y, x])
                        n_weak += bool(weak[y, x])
            out[:, r, c] = np.array([n_obs, n_weak, n_out]) / cell_px**2
    return out


#: Centres (x, y) px, dyadic so that no sampled point lies on a cell edge: deep inside, near
#: every border, over the border and far beyond it. Scene 0 is 53 x 70 (H x W), scene 1 40 x 24.
CENTRES = [
    (0, (30.375, 20.125)),
    (0, (1.625, 2.875)),  # near the top-left corner: half the patch is outside
    (0, (-3.125, 25.5)),  # left of the map
    (0, (68.875, 51.25)),  # near the bottom-right corner (partial cells: 53, 70 not / 8)
    (0, (75.5, 60.75)),  # beyond the bottom-right corner
    (0, (35.25, -40.0)),  # far above: the whole patch is outside
    (1, (12.125, 19.625)),
    (1, (23.5, 38.75)),  # bottom-right corner of the smaller map
    (1, (30.0, 10.125)),  # right of the smaller map, but inside scene 0's width
    (1, (-0.125, -0.375)),
]


@pytest.fixture(scope="module")
def two_scenes() -> list[Scene]:
    return [random_scene(53, 70, 1, "a"), random_scene(40, 24, 2, "b")]


@pytest.mark.parametrize("rotated", [False, True], ids=["identity", "rot90_and_mirror"])
def test_terrain_patches_match_naive_reference(two_scenes, rotated: bool) -> None:
    cell_px, size = 8, 6
    patches = TerrainPatches(two_scenes, cell_px, size)
    scene_index = torch.tensor([s for s, _ in CENTRES])
    centres = torch.tensor([c for _, c in CENTRES], dtype=torch.float32)
    if rotated:
        choices = [ROT0, ROT90, ROT180, ROT270, MIRROR, np.array(ROT90) @ np.array(MIRROR)]
        frame_list = [np.asarray(choices[i % len(choices)]) for i in range(len(CENTRES))]
        frames = torch.tensor(np.stack(frame_list), dtype=torch.float32)
        got = patches(scene_index, centres, frames)
    else:
        frame_list = [np.asarray(ROT0)] * len(CENTRES)
        got = patches(scene_index, centres)
    assert got.shape == (len(CENTRES), PATCH_CHANNELS, size, size)
    for a, ((s, centre), frame) in enumerate(zip(CENTRES, frame_list, strict=True)):
        want = reference_patch(two_scenes[s], cell_px, size, centre, frame)
        np.testing.assert_allclose(got[a].numpy(), want, atol=1e-6, err_msg=f"agent {a}")
    # The border cases are really exercised: some cells are outside, some partially.
    outside = got[:, 2]
    assert (outside == 1).any() and ((outside > 0) & (outside < 1)).any()
    beyond = got.permute(0, 2, 3, 1)[outside == 1]  # [N, 3] cells wholly beyond the map
    assert torch.equal(beyond, torch.tensor([1.0, 0.0, 1.0]).expand(len(beyond), 3))
    # Agent 5 is far above the map: its whole patch is "outside" and "obstacle".
    assert (got[5, 0] == 1).all() and (got[5, 2] == 1).all() and (got[5, 1] == 0).all()


def test_terrain_patches_reject_bad_arguments(two_scenes) -> None:
    with pytest.raises(ValueError, match="cell_px > 0"):
        TerrainPatches(two_scenes, 0, 4)
    with pytest.raises(ValueError, match="size >= 2"):
        TerrainPatches(two_scenes, 8, 1)
    with pytest.raises(ValueError, match="indexed 0..S-1"):
        TerrainPatches({0: two_scenes[0], 2: two_scenes[1]}, 8, 4)


@pytest.mark.parametrize("size", [6, 7])
def test_patch_in_rot90_frame_is_rot90_of_patch(two_scenes, size: int) -> None:
    """With ROT90 (local +x -> map +y), patch row r, column c samples the map at
    centre + (-(r - m), c - m) cell_px, which is where the unrotated patch's row c, column
    size - 1 - r samples (its offsets are symmetric: (size - 1 - r) - m = -(r - m)). So
    P_rot[r, c] = P[c, size - 1 - r], which is np.rot90 / torch.rot90(P, 1, (-2, -1))
    (counter-clockwise on screen, rows pointing down: the inverse of the frame's clockwise
    on-screen turn of x towards +y). The sample points are the same set, only permuted, so this
    holds exactly for any centre, not only for centres on cell corners."""
    patches = TerrainPatches(two_scenes, 8, size)
    scene_index = torch.tensor([s for s, _ in CENTRES])
    centres = torch.tensor([c for _, c in CENTRES], dtype=torch.float32)
    centres = centres + torch.rand(centres.shape, generator=torch.Generator().manual_seed(0))
    plain = patches(scene_index, centres)
    turn = torch.tensor(ROT90).expand(len(CENTRES), 2, 2)
    assert torch.equal(patches(scene_index, centres, turn), torch.rot90(plain, 1, (-2, -1)))
    # ... and not the other way round (the scene is random, so the two directions differ).
    assert not torch.equal(patches(scene_index, centres, turn), torch.rot90(plain, -1, (-2, -1)))
    # Two quarter turns are a half turn; the mirror y -> -y flips the patch's rows.
    half = torch.tensor(ROT180).expand(len(CENTRES), 2, 2)
    assert torch.equal(patches(scene_index, centres, half), torch.rot90(plain, 2, (-2, -1)))
    mirror = torch.tensor(MIRROR).expand(len(CENTRES), 2, 2)
    assert torch.equal(patches(scene_index, centres, mirror), plain.flip(-2))


# -- walkable lookups ----------------------------------------------------------------------------


def test_walkable_lookup_two_scenes() -> None:
    a = np.zeros((5, 7), np.uint8)  # H 5, W 7
    a[1, 3] = WALL
    a[2, :] = LAWN
    b = np.full((9, 4), WALL, np.uint8)  # H 9, W 4
    b[8, 0] = FREE
    b[0, 3] = LAWN
    scenes = [make_scene(a, "a"), make_scene(b, "b")]
    lookup = WalkableLookup(scenes)
    cases = [  # (scene, (x, y), walkable)
        (0, (3.5, 1.5), False),  # the wall pixel of a
        (0, (3.999, 1.001), False),
        (0, (4.0, 1.5), True),  # its right neighbour
        (0, (0.0, 0.0), True),
        (0, (6.99, 4.99), True),  # last pixel
        (0, (5.5, 2.5), True),  # lawn is walkable
        (0, (-0.01, 2.0), False),  # off the map: left, top, right, bottom
        (0, (2.0, -0.5), False),
        (0, (7.0, 0.5), False),  # x = W would wrap onto the next row without the check
        (0, (2.0, 5.0), False),
        (0, (1e6, -1e6), False),
        (1, (0.5, 8.5), True),  # b's only free pixel
        (1, (3.5, 0.5), True),  # b's lawn
        (1, (1.5, 8.5), False),
        (1, (4.5, 1.5), False),  # off b, although inside a's width
        (1, (0.5, 9.0), False),
        (1, (-1.0, 8.5), False),
    ]
    index = torch.tensor([s for s, _, _ in cases])
    xy = torch.tensor([p for _, p, _ in cases], dtype=torch.float32)
    want = torch.tensor([w for _, _, w in cases])
    assert torch.equal(lookup(index, xy), want)
    # Leading dimensions: [C, A, 2] points of agents [A]; agrees with Scene.is_walkable.
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(6, len(cases), 2, generator=g) * 14 - 2
    got = lookup(index, pts)
    assert got.shape == (6, len(cases))
    for j, s in enumerate(index.tolist()):
        assert np.array_equal(got[:, j].numpy(), scenes[s].is_walkable(pts[:, j].numpy()))


def test_prefer_walkable_order() -> None:
    c, a = 6, 3
    candidates = torch.arange(c * a * 2, dtype=torch.float32).reshape(c, a, 2)
    walkable = torch.tensor(
        [
            [False, True, False],
            [True, True, False],
            [False, True, False],
            [True, True, True],
            [True, True, False],
            [False, True, False],
        ]
    )
    got = prefer_walkable(candidates, walkable, 3)
    assert got.shape == (3, a, 2)
    # Agent 0: walkable draws 1, 3, 4, in drawn order. Agent 1: all walkable, first three.
    # Agent 2: one walkable draw (3), then the others in drawn order (0, 1).
    for agent, rows in enumerate([[1, 3, 4], [0, 1, 2], [3, 0, 1]]):
        assert torch.equal(got[:, agent], candidates[rows, agent]), agent
    # k = C keeps every candidate, walkable ones first.
    assert torch.equal(
        prefer_walkable(candidates, walkable, c)[:, 2], candidates[[3, 0, 1, 2, 4, 5], 2]
    )
    with pytest.raises(ValueError, match="7 goals from 6 candidates"):
        prefer_walkable(candidates, walkable, 7)


# -- frames --------------------------------------------------------------------------------------


def test_heading_frames() -> None:
    unit = torch.tensor([0.6, -0.8])
    walk = straight_history((10.0, 20.0), (3.0 * unit).tolist())
    still = torch.full((8, 2), 5.0)
    turn = torch.zeros(8, 2)
    turn[-2], turn[-1] = torch.tensor([1.0, 0.0]), torch.tensor([1.0, 1.0])  # p_-1 - p_-3
    history = torch.stack([walk, still, turn])
    frames = heading_frames(history)
    assert frames.shape == (3, 2, 2)
    torch.testing.assert_close(frames[0] @ torch.tensor([1.0, 0.0]), unit)
    torch.testing.assert_close(frames[1], torch.eye(2))
    s = 2**-0.5
    torch.testing.assert_close(frames[2, :, 0], torch.tensor([s, s]))
    eye = torch.eye(2).expand(3, 2, 2)
    torch.testing.assert_close(frames.transpose(1, 2) @ frames, eye)
    torch.testing.assert_close(torch.linalg.det(frames), torch.ones(3))
    mirror = torch.tensor([True, False, True])
    mirrored = heading_frames(history, mirror)
    torch.testing.assert_close(mirrored[:, :, 0], frames[:, :, 0])  # x axis kept
    torch.testing.assert_close(mirrored[[0, 2], :, 1], -frames[[0, 2], :, 1])  # y axis flipped
    torch.testing.assert_close(mirrored[1], frames[1])
    torch.testing.assert_close(mirrored.transpose(1, 2) @ mirrored, eye)
    torch.testing.assert_close(torch.linalg.det(mirrored), torch.tensor([-1.0, 1.0, -1.0]))


def test_own_frame_of_a_straight_walk_points_backwards() -> None:
    unit = torch.tensor([-0.8, 0.6])
    history = straight_history((200.0, 100.0), (4.0 * unit).tolist())[None]
    for mirror in (None, torch.tensor([True])):
        frames = heading_frames(history, mirror)
        offsets = own_frame(history, frames, 10.0)
        assert offsets.shape == (1, 7, 2)
        want_x = -4.0 * torch.arange(7, 0, -1, dtype=torch.float32) / 10.0
        torch.testing.assert_close(offsets[0, :, 0], want_x)
        torch.testing.assert_close(offsets[0, :, 1], torch.zeros(7), atol=1e-5, rtol=0)
    raw = own_frame(history, None, 10.0)
    torch.testing.assert_close(raw, (history[:, :-1] - history[:, -1:]) / 10.0)


# -- the sampler ---------------------------------------------------------------------------------


def striped_scene() -> Scene:
    """160 x 160, a wall column every 4 px (a quarter of the pixels), a solid wall border."""
    labels = np.zeros((160, 160), np.uint8)
    labels[:, ::4] = WALL
    labels[:8], labels[-8:], labels[:, :8], labels[:, -8:] = WALL, WALL, WALL, WALL
    return make_scene(labels, "stripes")


def sampler_histories() -> torch.Tensor:
    return torch.stack(
        [
            straight_history((40.0, 60.0), (2.5, 0.5)),
            straight_history((120.0, 100.0), (-1.0, -2.0)),
            torch.full((8, 2), 81.3),  # standing still
        ]
    )


def naive_kmeans(points: torch.Tensor, k: int, iters: int) -> torch.Tensor:
    """Lloyd's algorithm one cluster at a time, seeded with the first k points."""
    centres = points[:k].clone()
    for _ in range(iters):
        nearest = torch.stack([(points - c).norm(dim=-1) for c in centres]).argmin(0)
        for j in range(k):
            if (nearest == j).any():
                centres[j] = points[nearest == j].mean(0)
    return centres


def test_goal_sampler_shape_seeding_and_walkability() -> None:
    """Independent draws (no condensing): the first K walkable of 2K draws."""
    scene = striped_scene()
    sampler = GoalSampler(new_cvae(), [scene])
    history, index = sampler_histories(), torch.zeros(3, dtype=torch.int64)
    k, sigma = 8, 40.0  # a wide z, so that the untrained decoder spreads over several stripes

    def sample(seed: int) -> torch.Tensor:
        generator = torch.Generator().manual_seed(seed)
        return sampler.sample(history, index, k, generator, sigma, condense=False)

    goals = sample(3)
    assert goals.shape == (k, 3, 2) and goals.dtype == torch.float32
    assert torch.equal(goals, sample(3))
    assert not torch.allclose(goals, sample(4))
    assert scene.is_walkable(goals.numpy()).all()
    # The test is not vacuous: some of the 2K candidates drawn (the same pipeline, the same
    # seed) land on walls, and the goals are the walkable candidates in their drawn order.
    frames = heading_frames(history)
    offsets = own_frame(history, frames, SMALL.length_scale_px)
    patches = sampler.patches(index, history[:, -1], frames)
    draws = sampler.model.sample(
        offsets, patches, CANDIDATE_FACTOR * k, torch.Generator().manual_seed(3), sigma
    )
    candidates = history[:, -1] + torch.einsum("aij,kaj->kai", frames, draws) * 20.0
    ok = scene.is_walkable(candidates.detach().numpy())
    assert (~ok).any() and (ok.sum(0) >= k).all()
    for a in range(3):
        torch.testing.assert_close(goals[:, a], candidates[ok[:, a], a][:k].detach())


def test_goal_sampler_condenses_walkable_candidates() -> None:
    """With test-time sampling: the K goals are the k-means centres of the walkable ones among
    ``candidates`` draws (the same pipeline and seed), each on a wall moved to the nearest
    walkable draw, and seeded."""
    scene = striped_scene()
    config = dataclasses.replace(SMALL, candidates=64, kmeans_iters=5)
    sampler = GoalSampler(new_cvae(config=config), [scene])
    history, index = sampler_histories(), torch.zeros(3, dtype=torch.int64)
    k, sigma = 8, 40.0
    goals = sampler.sample(history, index, k, torch.Generator().manual_seed(3), sigma)
    assert goals.shape == (k, 3, 2)
    assert torch.equal(
        goals, sampler.sample(history, index, k, torch.Generator().manual_seed(3), sigma)
    )
    frames = heading_frames(history)
    offsets = own_frame(history, frames, SMALL.length_scale_px)
    patches = sampler.patches(index, history[:, -1], frames)
    draws = sampler.model.sample(offsets, patches, 64, torch.Generator().manual_seed(3), sigma)
    candidates = (history[:, -1] + torch.einsum("aij,kaj->kai", frames, draws) * 20.0).detach()
    ok = torch.from_numpy(scene.is_walkable(candidates.numpy()))
    assert (~ok).any() and (ok.sum(0) >= k).all()
    assert scene.is_walkable(goals.numpy()).all()
    moved = 0
    for a in range(3):
        points = candidates[ok[:, a], a]
        want = naive_kmeans(points, k, 5)
        # A centre on a wall stripe goes to the nearest walkable candidate.
        off = ~torch.from_numpy(scene.is_walkable(want.numpy()))
        nearest = torch.cdist(want, points).argmin(-1)
        want[off] = points[nearest[off]]
        moved += int(off.sum())
        torch.testing.assert_close(goals[:, a], want, atol=1e-4, rtol=0)
    assert moved > 0  # the stripes put some centres on walls
    # The best-of-K protocol's way: every candidate condensed, goals wherever they fall; and
    # k independent draws are the first k draws.
    free = sampler.sample(
        history, index, k, torch.Generator().manual_seed(3), sigma, walkable_only=False
    )
    for a in range(3):
        torch.testing.assert_close(
            free[:, a], naive_kmeans(candidates[:, a], k, 5), atol=1e-4, rtol=0
        )
    assert not scene.is_walkable(free.numpy()).all()
    plain = sampler.sample(
        history, index, k, torch.Generator().manual_seed(3), sigma, False, condense=False
    )
    torch.testing.assert_close(plain, candidates[:k], atol=1e-5, rtol=0)


def test_goal_sampler_rejects_bad_input() -> None:
    sampler = GoalSampler(new_cvae(), [striped_scene()])
    history, index = sampler_histories(), torch.zeros(3, dtype=torch.int64)
    with pytest.raises(ValueError, match=r"history must be \[A, 8, 2\].*got \[3, 7, 2\]"):
        sampler.sample(history[:, 1:], index)
    with pytest.raises(ValueError, match=r"history must be \[A, 8, 2\].*got \[3, 8, 3\]"):
        sampler.sample(torch.cat([history, history[..., :1]], -1), index)
    with pytest.raises(ValueError, match=r"history must be \[A, 8, 2\].*got \[8, 2\]"):
        sampler.sample(history[0], index[:1])
    bad = history.clone()
    bad[1, 4, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN or infinite"):
        sampler.sample(bad, index)
    bad[1, 4, 0] = float("inf")
    with pytest.raises(ValueError, match="NaN or infinite"):
        sampler.sample(bad, index)
    with pytest.raises(ValueError, match="k must be >= 1, got 0"):
        sampler.sample(history, index, k=0)


def test_goal_sampler_is_rotation_equivariant() -> None:
    """np.rot90 of the label map (counter-clockwise on screen) sends pixel (col x, row y) to
    (col y, row W - 1 - x), i.e. the continuous point (x, y) to T(x, y) = (y, W - x), whose
    linear part Q = [[0, 1], [-1, 0]] is a rotation. Rotating the histories with T must rotate
    the goals with T, with the same generator seed: the heading frames turn with Q, so the
    own-frame offsets are unchanged, and the patches sample the images under T of the same
    points. The cell grids correspond exactly because H and W are multiples of cell_px (no
    partial cells on the right / bottom that would move to the left / top), and the
    coordinates are dyadic, so that W - x is exact in float32. The scene has obstacles and
    lawns near the pedestrians and the patches reach over the map border."""
    h, w = 96, 128
    g = np.random.default_rng(5)
    labels = g.choice([FREE, WALL, LAWN], size=(h, w), p=[0.7, 0.15, 0.15]).astype(np.uint8)
    scene = make_scene(labels, "plain")
    turned = make_scene(np.rot90(labels), "turned")
    assert turned.height == w and turned.width == h
    model = new_cvae(1)
    history = torch.stack(
        [
            straight_history((20.25, 30.5), (2.5, 1.25)),
            straight_history((100.75, 80.125), (-1.5, 2.75)),
            straight_history((6.5, 90.0), (0.0, -3.0)),  # near the corner: patch over the border
        ]
    )
    # (A pedestrian standing still is left out: its frame is the identity, the map's own axes,
    # in both maps, so its goals turn with the map only if the model happens to be isotropic.)

    def transform(xy: torch.Tensor) -> torch.Tensor:
        return torch.stack([xy[..., 1], w - xy[..., 0]], -1)

    # The map really is turned by T: same terrain at a point and at its image.
    pts = torch.rand(200, 2, generator=torch.Generator().manual_seed(0)) * torch.tensor([w, h])
    np.testing.assert_array_equal(
        scene.terrain[pts[:, 1].long(), pts[:, 0].long()],
        turned.terrain[transform(pts)[:, 1].long(), transform(pts)[:, 0].long()],
    )
    index = torch.zeros(3, dtype=torch.int64)
    for sigma in (1.0, 30.0):
        goals = GoalSampler(model, [scene]).sample(
            history, index, 10, torch.Generator().manual_seed(7), sigma, condense=False
        )
        turned_goals = GoalSampler(model, [turned]).sample(
            transform(history), index, 10, torch.Generator().manual_seed(7), sigma, condense=False
        )
        torch.testing.assert_close(turned_goals, transform(goals), atol=1e-3, rtol=0)
    # Test-time sampling is equivariant too, up to rounding: a candidate within float error of
    # a Voronoi boundary may join the other centre, which moves both by a fraction of a px.
    ttst = new_cvae(1, dataclasses.replace(SMALL, candidates=64))
    goals = GoalSampler(ttst, [scene]).sample(
        history, index, 10, torch.Generator().manual_seed(7), 30.0
    )
    turned_goals = GoalSampler(ttst, [turned]).sample(
        transform(history), index, 10, torch.Generator().manual_seed(7), 30.0
    )
    torch.testing.assert_close(turned_goals, transform(goals), atol=0.5, rtol=0)
    # The patches themselves are the same (sampled in the pedestrians' own frames).
    frames = heading_frames(history)
    plain_patches = TerrainPatches([scene], SMALL.cell_px, SMALL.patch_cells)
    turned_patches = TerrainPatches([turned], SMALL.cell_px, SMALL.patch_cells)
    p = plain_patches(index, history[:, -1], frames)
    q = turned_patches(index, transform(history)[:, -1], heading_frames(transform(history)))
    assert torch.equal(p, q) and (p[:, 0] > 0).any() and (p[:, 2] > 0).any()


def test_metric_frame_sampler_is_scale_equivariant() -> None:
    """With ``frame_m_per_px`` the CVAE sees pedestrians and terrain at one metric resolution:
    the same scene drawn at twice the resolution (each pixel a 2 x 2 block, half the metres per
    pixel), with the histories doubled, gives the doubled goals for the same seed (the patches'
    cells cover the same metres, the own-frame offsets are equal). In scene pixels (the
    default) the model sees a different pedestrian and gives different goals."""
    h, w = 48, 64
    g = np.random.default_rng(3)
    labels = g.choice([FREE, WALL, LAWN], size=(h, w), p=[0.7, 0.15, 0.15]).astype(np.uint8)
    coarse = make_scene(labels, "coarse")
    fine = dataclasses.replace(
        make_scene(np.kron(labels, np.ones((2, 2), np.uint8)), "fine"),
        metres_per_pixel=coarse.metres_per_pixel / 2,
    )
    history = torch.stack(
        [
            straight_history((20.25, 30.5), (2.5, 1.25)),
            straight_history((50.75, 40.125), (-1.5, 2.75)),
        ]
    )
    index = torch.zeros(2, dtype=torch.int64)
    metric = dataclasses.replace(SMALL, frame_m_per_px=0.04, candidates=64)
    for config, equal in (
        (metric, True),
        (dataclasses.replace(metric, frame_m_per_px=None), False),
    ):
        model = new_cvae(4, config)
        goals = GoalSampler(model, [coarse]).sample(
            history, index, 6, torch.Generator().manual_seed(2), 3.0, walkable_only=False
        )
        fine_goals = GoalSampler(model, [fine]).sample(
            2 * history, index, 6, torch.Generator().manual_seed(2), 3.0, walkable_only=False
        )
        close = torch.allclose(fine_goals, 2 * goals, atol=1e-3, rtol=1e-5)
        assert close == equal, config


def test_best_of_k_goal_error() -> None:
    goals = torch.tensor([[[0.0, 0.0], [10.0, 0.0]], [[3.0, 4.0], [10.0, 1.0]]])  # [K 2, A 2]
    truth = torch.tensor([[3.0, 0.0], [10.0, 3.0]])
    torch.testing.assert_close(best_of_k_goal_error(goals, truth), torch.tensor([3.0, 2.0]))


# -- checkpoints ---------------------------------------------------------------------------------


def test_checkpoint_round_trip(tmp_path) -> None:
    config = EndpointCVAEConfig(**{**SMALL.to_dict(), "sample_sigma": 1.3})
    model = new_cvae(2, config)
    path = save_endpoint_cvae(tmp_path / "g.safetensors", model, card={"note": "toy", "x": 1.5})
    loaded, card = load_endpoint_cvae(path)
    assert card == {"note": "toy", "x": 1.5}
    assert loaded.config == config and not loaded.training
    scene = striped_scene()
    history, index = sampler_histories(), torch.zeros(3, dtype=torch.int64)
    a = GoalSampler(model, [scene]).sample(history, index, 5, torch.Generator().manual_seed(0))
    b = GoalSampler(loaded, [scene]).sample(history, index, 5, torch.Generator().manual_seed(0))
    assert torch.equal(a, b)


def write_raw(path: Path, tensors: dict, **metadata: str) -> Path:
    save_file(tensors, str(path), metadata=metadata)
    return path


@pytest.fixture(scope="module")
def good_checkpoint(tmp_path_factory) -> Path:
    return save_endpoint_cvae(tmp_path_factory.mktemp("ckpt") / "good.safetensors", new_cvae())


def test_checkpoint_truncated(tmp_path, good_checkpoint) -> None:
    data = good_checkpoint.read_bytes()
    for n, what in [(len(data) // 2, "unreadable"), (5, "truncated or corrupt"), (0, "truncated")]:
        path = tmp_path / f"cut{n}.safetensors"
        path.write_bytes(data[:n])
        with pytest.raises(CheckpointError, match=what):
            load_endpoint_cvae(path)


def test_checkpoint_of_another_format(tmp_path) -> None:
    path = save_nsp(tmp_path / "nsp.safetensors", NSPModel(NSPConfig()))
    with pytest.raises(CheckpointError, match="not a goal-sampler checkpoint.*nsp-env/nsp"):
        load_endpoint_cvae(path)
    pt = tmp_path / "last.pt"
    torch.save({"a": torch.zeros(2)}, pt)
    with pytest.raises(CheckpointError, match="torch/pickle file"):
        load_endpoint_cvae(pt)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_endpoint_cvae(tmp_path / "missing.safetensors")


def test_checkpoint_bad_schema_config_and_weights(tmp_path, good_checkpoint) -> None:
    tensors = load_file(good_checkpoint)
    config = SMALL.to_dict()
    ok = {"format": FORMAT, "schema_version": str(SCHEMA_VERSION), "card": "{}"}
    # Sanity: the raw writer gives a loadable file, so each failure below is the one change.
    load_endpoint_cvae(write_raw(tmp_path / "ok.st", tensors, **ok, config=json.dumps(config)))
    path = write_raw(
        tmp_path / "v2.st", tensors, **{**ok, "schema_version": "2"}, config=json.dumps(config)
    )
    with pytest.raises(CheckpointError, match="schema version 2; this nsp-env reads version 1"):
        load_endpoint_cvae(path)
    path = write_raw(tmp_path / "key.st", tensors, **ok, config=json.dumps({**config, "bogus": 3}))
    with pytest.raises(CheckpointError, match=r"unknown EndpointCVAEConfig fields \['bogus'\]"):
        load_endpoint_cvae(path)
    path = write_raw(tmp_path / "noconf.st", tensors, **ok)
    with pytest.raises(CheckpointError, match="unreadable goal-sampler checkpoint.*config"):
        load_endpoint_cvae(path)
    bigger = json.dumps({**config, "hidden_dim": 48})
    path = write_raw(tmp_path / "shape.st", tensors, **ok, config=bigger)
    with pytest.raises(CheckpointError, match="weights do not match its config"):
        load_endpoint_cvae(path)
    missing = {k: v for k, v in tensors.items() if k != "decoder.0.bias"}
    path = write_raw(tmp_path / "missing.st", missing, **ok, config=json.dumps(config))
    with pytest.raises(CheckpointError, match="weights do not match its config"):
        load_endpoint_cvae(path)


# -- training ------------------------------------------------------------------------------------

EPOCHS = 3


class Killed(Exception):
    """Stands in for the process being killed."""


def straight_walks(n: int, seed: int) -> WindowBatch:
    """Noisy straight walks, 20 frames, in px, in the middle of a 400 x 400 map."""
    g = np.random.default_rng(seed)
    start = g.uniform(120, 280, (n, 1, 2))
    step = g.uniform(-4, 4, (n, 1, 2))
    t = np.arange(20)[None, :, None]
    positions = start + step * t + g.normal(0, 0.3, (n, 20, 2))
    return WindowBatch.from_numpy(positions, "px", ("free",), np.zeros(n, np.int64), np.arange(n))


@pytest.fixture(scope="module")
def goal_data():
    scene = make_scene(np.zeros((400, 400), np.uint8), "free")
    return straight_walks(40, 0), straight_walks(12, 1), [scene]


def train_config() -> GoalTrainConfig:
    return GoalTrainConfig(epochs=EPOCHS, lr=2e-3, batch_size=16, seed=0)


def run_training(out: Path, data, resume: bool = True) -> dict:
    train, val, scenes = data
    return train_goal_sampler(
        out, train, val, scenes, scenes, train_config(), SMALL, resume=resume, card={"run": "t"}
    )


def read_log(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def unbroken(tmp_path_factory, goal_data) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("unbroken") / "goals"
    return out, run_training(out, goal_data)


def assert_same_best(a: Path, b: Path) -> None:
    ta, tb = load_file(a / "best.safetensors"), load_file(b / "best.safetensors")
    assert ta.keys() == tb.keys() and all(torch.equal(ta[k], tb[k]) for k in ta)
    (ma, ca), (mb, cb) = (
        load_endpoint_cvae(a / "best.safetensors"),
        load_endpoint_cvae(b / "best.safetensors"),
    )
    assert ma.config == mb.config and ca == cb


def test_training_writes_files_and_tunes_sigma(unbroken, goal_data) -> None:
    out, summary = unbroken
    assert {"last.pt", "log.csv", "best.safetensors"} <= {p.name for p in out.iterdir()}
    rows = read_log(out / "log.csv")
    assert [int(r["epoch"]) for r in rows] == list(range(EPOCHS))
    losses = [float(r["train_loss"]) for r in rows]
    errors = [float(r["val_goal_error_px"]) for r in rows]
    assert np.isfinite(losses).all() and np.isfinite(errors).all()
    assert losses[-1] < losses[0]
    model, card = load_endpoint_cvae(out / "best.safetensors")
    assert card["run"] == "t" and card["epoch"] == int(np.argmin(errors))
    assert card["sample_sigma"] in SIGMA_GRID and model.config.sample_sigma == card["sample_sigma"]
    by_sigma = {float(s): e for s, e in card["val_goal_error_by_sigma"].items()}
    assert set(by_sigma) == set(SIGMA_GRID)
    assert card["sample_sigma"] == min(by_sigma, key=by_sigma.get)
    assert card["val_goal_error_px"] == by_sigma[card["sample_sigma"]]
    # ... and the walkability of best-of-K goals, against both settings.
    assert model.config.best_of_k_walkable == card["best_of_k_walkable"]
    other = card["val_goal_error_by_sigma_other_walkability"]
    assert set(map(float, other)) == set(SIGMA_GRID)
    assert card["val_goal_error_px"] <= min(other.values())
    assert summary == card
    # The stored sigma is the one used: the selected validation error is reproduced.
    _, val, scenes = goal_data
    got = goal_training.goal_error(GoalSampler(model, scenes), val)
    assert got == pytest.approx(card["val_goal_error_px"], rel=1e-6)
    last = torch.load(out / "last.pt", weights_only=True)
    assert last["epoch"] == EPOCHS - 1 and json.loads(last["best"])["epoch"] == card["epoch"]


def test_resume_of_a_finished_run_trains_no_more(tmp_path, unbroken, goal_data, monkeypatch):
    out, summary = unbroken
    before = (out / "last.pt").read_bytes()
    calls = []
    original = goal_training.EndpointCVAE.loss
    monkeypatch.setattr(
        goal_training.EndpointCVAE,
        "loss",
        lambda self, *a: calls.append(1) or original(self, *a),
    )
    again = run_training(out, goal_data, resume=True)
    assert calls == []  # no training step
    assert len(read_log(out / "log.csv")) == EPOCHS
    assert (out / "last.pt").read_bytes() == before
    assert again == summary


# 40 pedestrians in batches of 16: 3 batches per epoch, then one validation (goal_error) and
# one last.pt (save_last_state). Killing goal_error's 2nd call dies in epoch 2 after its
# updates, with only epoch 1 (index 0) checkpointed; killing save_last_state's 2nd call dies
# after epoch 2's CSV row and best checkpoint but before its last.pt, so the
# resumed run redoes epoch 2 and must not log it twice.
@pytest.mark.parametrize(
    ("target", "call"),
    [("goal_error", 2), ("save_last_state", 2)],
    ids=["mid_epoch", "pre_last"],
)
def test_interrupted_training_resumes_bitwise(
    tmp_path, monkeypatch, goal_data, unbroken, target: str, call: int
) -> None:
    out = tmp_path / "goals"
    original, count = getattr(goal_training, target), [0]

    def dying(*args, **kwargs):
        count[0] += 1
        if count[0] == call:
            raise Killed(target)
        return original(*args, **kwargs)

    with monkeypatch.context() as m:
        m.setattr(goal_training, target, dying)
        with pytest.raises(Killed):
            run_training(out, goal_data)
    assert torch.load(out / "last.pt", weights_only=True)["epoch"] == 0
    torch.manual_seed(4321)  # a fresh process: other global RNG state
    summary = run_training(out, goal_data)
    assert [int(r["epoch"]) for r in read_log(out / "log.csv")] == list(range(EPOCHS))
    unbroken_out, unbroken_summary = unbroken
    assert_same_best(unbroken_out, out)
    assert summary == unbroken_summary
    rows_a, rows_b = read_log(unbroken_out / "log.csv"), read_log(out / "log.csv")
    for ra, rb in zip(rows_a, rows_b, strict=True):
        ra.pop("wall_s"), rb.pop("wall_s")
        assert ra == rb


def test_fresh_run_ignores_the_old_folder(tmp_path, goal_data, unbroken) -> None:
    out = tmp_path / "goals"
    run_training(out, goal_data)
    run_training(out, goal_data, resume=False)
    assert [int(r["epoch"]) for r in read_log(out / "log.csv")] == list(range(EPOCHS))
    assert_same_best(unbroken[0], out)


def test_resume_refuses_a_run_of_another_model_config(tmp_path, goal_data, unbroken) -> None:
    """Resuming a folder trained with other settings (here the metric frame switched on) would
    continue its weights under the new ones: refused, with the way out; --no-resume works."""
    out = tmp_path / "goals"
    run_training(out, goal_data)
    train, val, scenes = goal_data
    metric = dataclasses.replace(SMALL, frame_m_per_px=0.04)
    with pytest.raises(ValueError, match=r"frame_m_per_px: None -> 0.04.*--no-resume"):
        train_goal_sampler(out, train, val, scenes, scenes, train_config(), metric)
    train_goal_sampler(out, train, val, scenes, scenes, train_config(), metric, resume=False)
    assert load_endpoint_cvae(out / "best.safetensors")[0].config.frame_m_per_px == 0.04


def test_sampling_in_blocks_changes_no_goal(monkeypatch) -> None:
    """The decoder and k-means run a block of pedestrians at a time (bounded memory on the
    large univ test set); tiny blocks give the goals of one block, to float rounding."""
    import nsp_env.goals.condense as condense
    import nsp_env.goals.endpoint_cvae as endpoint_cvae

    scene = striped_scene()
    config = dataclasses.replace(SMALL, candidates=64, kmeans_iters=5)
    sampler = GoalSampler(new_cvae(config=config), [scene])
    history, index = sampler_histories(), torch.zeros(3, dtype=torch.int64)

    def sample() -> torch.Tensor:
        return sampler.sample(history, index, 8, torch.Generator().manual_seed(3), 40.0)

    whole = sample()
    monkeypatch.setattr(endpoint_cvae, "DECODE_ROWS", 64)  # one pedestrian per block
    monkeypatch.setattr(condense, "KMEANS_ENTRIES", 2 * 64 * 8)  # two per block
    torch.testing.assert_close(sample(), whole, atol=1e-4, rtol=0)


def test_goal_model_config_options() -> None:
    from nsp_env.goals.training import goal_model_config

    assert goal_model_config("cvae").recon_sigma_px == 10.0
    config = goal_model_config("cvae", recon_sigma_px=20.0)
    assert config.recon_sigma_px == 20.0 and config.frame_m_per_px is None
    with pytest.raises(ValueError, match="options of the endpoint CVAE"):
        goal_model_config("unet", recon_sigma_px=20.0)
