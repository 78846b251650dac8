"""Dataset loaders: NSP pickles, neighbour recovery, TrajNet, raw SDD, Social-GAN, errors."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import torch

from nsp_env.datasets import (
    SDD_VAL_VIDEOS,
    DatasetError,
    WindowBatch,
    finite_difference_velocity,
    load_homography,
    load_nsp_split,
    load_raw_table,
    load_sdd_raw,
    load_sgan,
    load_trajnet_table,
    raw_windows,
    read_nsp_pickle,
    read_raw_file,
    read_sgan_file,
    read_trajnet_file,
    read_ynet_goals,
    sdd_nsp_splits,
    sgan_to_pixels,
    sgan_windows,
    translate_to_origin,
)
from nsp_env.datasets.neighbours import match_windows
from nsp_env.datasets.nsp_pickle import recover_video_cached

# ------------------------------------------------------------------ fixtures


@pytest.fixture(scope="session")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A private cache folder, so tests never read a stale user cache nor write to ~/.cache."""
    return tmp_path_factory.mktemp("nsp_cache")


@pytest.fixture(scope="session")
def nsp_test(data_root: Path, cache: Path) -> WindowBatch:
    return load_nsp_split(data_root, "test", cache=cache)


# ------------------------------------------------------------------ container helpers


def test_finite_difference_velocity_hand_example() -> None:
    p = torch.tensor([[[0.0, 0.0], [0.4, 0.0], [1.2, 0.4], [1.2, 0.4]]])
    v = finite_difference_velocity(p, dt=0.4)
    expected = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [2.0, 1.0], [0.0, 0.0]]])
    torch.testing.assert_close(v, expected)
    valid = torch.tensor([[True, True, False, True]])
    v = finite_difference_velocity(p, dt=0.4, valid=valid)
    torch.testing.assert_close(v, torch.tensor([[[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 0.0]]]))


def _toy_batch() -> WindowBatch:
    """Two agents in window 0 and one in window 1, 3 frames, hand-made neighbours."""
    pos = np.array(
        [
            [[0, 0], [1, 0], [2, 0]],
            [[10, 0], [10, 1], [10, 2]],
            [[5, 5], [5, 5], [5, 5]],
        ],
        dtype=np.float64,
    )
    nb = {
        # agent 0 sees agent 1 (predicted) at frames 0..2 and a context agent at frame 1
        "positions": np.array([[10, 0], [10, 1], [3, 3], [10, 2], [0, 0], [1, 0], [2, 0]], float),
        "velocities": np.zeros((7, 2)),
        "agent": np.array([0, 0, 0, 0, 1, 1, 1]),
        "frame": np.array([0, 1, 1, 2, 0, 1, 2]),
        "is_predicted": np.array([1, 1, 0, 1, 1, 1, 1], bool),
        "index": np.array([1, 1, -1, 1, 0, 0, 0]),
        "class": np.array([1, 1, 4, 1, 1, 1, 1]),
    }
    return WindowBatch.from_numpy(
        positions=pos,
        units="px",
        scene_names=["a", "b"],
        scene_index=np.array([0, 0, 1]),
        window_id=np.array([0, 0, 1]),
        has_neighbours=np.ones(3, bool),
        neighbours=nb,
    )


def test_translate_and_substitute() -> None:
    b = _toy_batch()
    tr = translate_to_origin(b)
    torch.testing.assert_close(tr.positions[:, 0], torch.zeros(3, 2))
    # neighbour of agent 1 is shifted by agent 1's origin (10, 0), not the neighbour's
    torch.testing.assert_close(tr.neighbour_positions[4], torch.tensor([-10.0, 0.0]))
    torch.testing.assert_close(tr.goals_oracle[0], torch.tensor([2.0, 0.0]))
    # test-time substitution: predicted neighbours read from the given agent positions
    pred = b.positions + 100.0
    sub = b.neighbour_states_from(pred)
    torch.testing.assert_close(sub[0], torch.tensor([110.0, 100.0]))
    torch.testing.assert_close(sub[2], torch.tensor([3.0, 3.0]))  # context keeps GT
    assert b.neighbour_counts().tolist() == [[1, 2, 1], [1, 1, 1], [0, 0, 0]]


def test_select_and_concat() -> None:
    b = _toy_batch()
    only0 = b.select(torch.tensor([0, 2]))
    assert only0.num_agents == 2
    # agent 1 dropped: its edges go, and agent 0's view of it becomes context
    assert not bool(only0.neighbour_is_predicted.any())
    assert (only0.neighbour_index == -1).all()
    assert only0.scene_names == ("a", "b")
    both = WindowBatch.concat([b, b])
    assert both.num_agents == 6 and both.num_windows == 4 and both.num_edges == 14
    assert both.neighbour_index[7:].tolist() == [4, 4, -1, 4, 3, 3, 3]
    assert both.scene_names == ("a", "b")


# ------------------------------------------------------------------ NSP pickles


def test_nsp_counts(data_root: Path) -> None:
    test = read_nsp_pickle(data_root / "sdd/nsp/test.pickle")
    train = read_nsp_pickle(data_root / "sdd/nsp/train.pickle")
    assert sum(len(v) for v in test.values()) == 2123
    assert sum(1 for v in test.values() if len(v)) == 16
    assert sum(len(v) for v in train.values()) == 6438
    assert sum(1 for v in train.values() if len(v)) == 27
    # box centres: every coordinate is a multiple of 0.5 px
    allp = np.concatenate([v.reshape(-1, 2) for v in test.values()])
    assert np.all((allp * 2) % 1 == 0)


def test_ynet_goals_aligned(data_root: Path) -> None:
    test = read_nsp_pickle(data_root / "sdd/nsp/test.pickle")
    goals = read_ynet_goals(data_root / "sdd/nsp/goals_Ynet.pickle")
    assert set(goals) == {v for v, p in test.items() if len(p)}
    total = 0
    for video, (oracle, g) in goals.items():  # paired by NAME
        pos = test[video]
        assert g.shape == (20, len(pos), 2) and oracle.shape == (len(pos), 2)
        d = np.linalg.norm(g - pos[None, :, -1], axis=-1)
        nearest = g[np.argmin(d, axis=0), np.arange(len(pos))]
        np.testing.assert_array_equal(nearest, oracle)
        total += len(pos)
    assert total == 2123


def test_nsp_test_batch(nsp_test: WindowBatch) -> None:
    b = nsp_test
    assert b.num_agents == 2123 and len(b.scene_names) == 16 and b.units == "px"
    assert b.goals_ynet is not None and tuple(b.goals_ynet.shape) == (20, 2123, 2)
    # oracle goal among the 20 (Y-net goals carried through the batch, agent for agent)
    d = (b.goals_ynet - b.goals_oracle[None]).norm(dim=-1).min(dim=0).values
    best20_fde = float(d.mean())
    assert 10.0 < best20_fde < 11.5  # README: best-of-20 goal error ~10.7 px
    # edges sorted by (agent, frame), predicted neighbours first
    seg = b.neighbour_segment * 2 + (~b.neighbour_is_predicted).long()
    assert bool((seg[1:] >= seg[:-1]).all())
    # predicted neighbours are the same-window agents' own positions
    p = b.neighbour_is_predicted
    idx = b.neighbour_index[p]
    assert bool((b.window_id[idx] == b.window_id[b.neighbour_agent[p]]).all())
    assert bool((idx != b.neighbour_agent[p]).all())
    torch.testing.assert_close(
        b.neighbour_positions[p], b.positions[idx, b.neighbour_frame[p]], rtol=0, atol=0
    )
    assert bool((b.neighbour_index[~p] == -1).all())


def test_nsp_test_neighbour_coverage(nsp_test: WindowBatch) -> None:
    b = nsp_test
    cov = float(b.has_neighbours.float().mean())
    assert cov >= 0.85, cov  # README: 1,807 / 2,123 frame-0 positions match TrajNet
    # hyang_3 has no usable per-frame table: its agents go without neighbours
    h3 = b.scene_index == b.scene_names.index("hyang_3")
    assert not bool(b.has_neighbours[h3].any()) and int(h3.sum()) == 316
    counts = b.neighbour_counts()[b.has_neighbours].float()
    mean = float(counts.mean())
    assert 3.0 < mean < 30.0, mean  # measured 8.6 neighbours per agent-frame
    assert int(counts.max()) < 121  # the reference supplement's slot count
    # every recovered NSP window holds >= 2 pedestrians, so nearly everyone has a partner
    partner = torch.zeros(b.num_agents, dtype=torch.bool)
    partner[b.neighbour_agent[b.neighbour_is_predicted]] = True
    assert float(partner[b.has_neighbours].float().mean()) > 0.99
    # a context neighbour is never the agent itself (its own track is excluded)
    ctx = ~b.neighbour_is_predicted
    own = b.positions[b.neighbour_agent[ctx], b.neighbour_frame[ctx]]
    assert float((b.neighbour_positions[ctx] - own).norm(dim=-1).min()) > 0.5


def test_windows_recovered_consistently(nsp_test: WindowBatch) -> None:
    b = nsp_test
    m = b.has_neighbours
    # one window = one start frame per video; windows never overlap (stride 20)
    for _name, sb in b.per_scene():
        if not bool(sb.has_neighbours.any()):
            continue
        st = sb.start_frame[sb.has_neighbours]
        wid = sb.window_id[sb.has_neighbours]
        pairs = np.unique(wid.numpy() * (1 << 32) + st.numpy())
        assert pairs.size == np.unique(wid.numpy()).size
        starts = torch.unique(st)
        assert bool((starts[1:] - starts[:-1] >= 20 * 12).all())
        # the list order is window order: start frames never decrease along the pickle
        assert bool((st[1:] >= st[:-1]).all())
    assert bool((b.start_frame[m] % 12 == 0).all()) and bool((b.start_frame[~m] == -1).all())


def test_trajnet_pixels_match_nsp_exactly(data_root: Path) -> None:
    test = read_nsp_pickle(data_root / "sdd/nsp/test.pickle")
    for video in ("coupa_1", "hyang_0", "little_3", "nexus_6"):
        table = load_trajnet_table(video, data_root, "test")
        m = match_windows(table, test[video])
        assert bool((m.start_time >= 0).all())
        hit = m.rows >= 0
        got = table.xy[m.rows[hit]]
        want = test[video][hit]
        np.testing.assert_allclose(got, want, atol=1e-6, rtol=0)  # same half-pixel grid
        assert hit.mean() > 0.9


def test_recovery_cache(data_root: Path, tmp_path: Path) -> None:
    pos = read_nsp_pickle(data_root / "sdd/nsp/test.pickle")["quad_1"]
    a = recover_video_cached(data_root, "quad_1", pos, cache=tmp_path)
    files = list((tmp_path / "nsp_neighbours").iterdir())
    assert len(files) == 1 and files[0].suffix == ".npz"  # no temp file left behind
    b = recover_video_cached(data_root, "quad_1", pos, cache=tmp_path)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    # raw annotations (all classes) serve quad_1: context includes non-pedestrians
    assert a["has_neighbours"].all() and (a["nb_class"] != 1).any()


def test_recovery_cache_env(
    data_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("NSP_CACHE", str(tmp_path / "c"))
    pos = read_nsp_pickle(data_root / "sdd/nsp/test.pickle")["quad_3"]
    recover_video_cached(data_root, "quad_3", pos)
    assert len(list((tmp_path / "c" / "nsp_neighbours").glob("quad_3_*.npz"))) == 1


@pytest.mark.slow
def test_nsp_splits(data_root: Path, cache: Path) -> None:
    s = sdd_nsp_splits(data_root, cache=cache)
    assert set(s) == {"train", "val", "test"}
    assert s["train"].num_agents + s["val"].num_agents == 6438
    assert set(s["val"].scene_names) == set(SDD_VAL_VIDEOS)
    assert not set(s["val"].scene_names) & set(s["train"].scene_names)
    frac = s["val"].num_agents / 6438
    assert 0.12 < frac < 0.2, frac
    assert float(s["train"].has_neighbours.float().mean()) > 0.8
    assert s["train"].goals_ynet is None and s["test"].goals_ynet is not None


def test_trajnet_windows(data_root: Path) -> None:
    from nsp_env.datasets import load_sdd_trajnet

    b = load_sdd_trajnet(data_root, "test", videos=["quad_2", "little_2"])
    assert b.units == "px" and b.scene_names == ("quad_2", "little_2")
    assert b.num_agents == 30 + 42  # one agent per TrajNet segment
    assert bool(b.has_neighbours.all())
    # segments starting together share a window; neighbours are only other pedestrians
    assert bool((b.neighbour_class == 1).all())
    ctx = ~b.neighbour_is_predicted
    own = b.positions[b.neighbour_agent[ctx], b.neighbour_frame[ctx]]
    assert float((b.neighbour_positions[ctx] - own).norm(dim=-1).min()) > 0.5


# ------------------------------------------------------------------ raw SDD


def test_raw_table_and_windows(data_root: Path) -> None:
    table = load_raw_table("quad_1", data_root)
    assert set(np.unique(table.frame % 12)) == {0}
    assert np.all((table.xy * 2) % 1 == 0)
    b = raw_windows(table)
    assert b.num_agents == 20 and b.num_windows == 2  # the 20 NSP test pedestrians of quad_1
    nsp = read_nsp_pickle(data_root / "sdd/nsp/test.pickle")["quad_1"]
    mine = sorted(p.tobytes() for p in b.positions.numpy().astype(np.float64))
    assert mine == sorted(p.tobytes() for p in nsp)


@pytest.mark.slow
def test_raw_windows_reproduce_nsp(data_root: Path, cache: Path) -> None:
    """Spec 1.4 preprocessing on the raw videos gives back the released NSP windows."""
    raw = load_sdd_raw(data_root, with_neighbours=False)
    common = released = 0
    for split in ("train", "test"):
        pickle = read_nsp_pickle(data_root / f"sdd/nsp/{split}.pickle")
        for video, pos in pickle.items():
            if video not in raw.scene_names or not len(pos):
                continue
            mine = raw.select_scenes([video]).positions.numpy().astype(np.float64)
            # multisets: a pedestrian standing still repeats exactly in consecutive windows
            a = Counter(p.tobytes() for p in mine)
            b = Counter(p.tobytes() for p in pos)
            common += sum((a & b).values())
            released += len(pos)
    assert released == 441
    assert common >= 438  # 3 pedestrians of one gates_4 window differ in the outlier filter


# ------------------------------------------------------------------ ETH/UCY


def _write(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


def test_sgan_window_count_synthetic(tmp_path: Path) -> None:
    # 24 distinct frames (step 10). ped 1 at all 24; ped 2 at frames 0..21 (22 frames); ped 3
    # at frames 5..23 (19 frames, never complete).
    lines = []
    for k in range(24):
        f = 10 * k
        lines.append(f"{f}\t1\t{0.1 * k:.2f}\t0.0")
        if k <= 21:
            lines.append(f"{f}\t2\t{0.1 * k:.2f}\t1.0")
        if 5 <= k <= 23:
            lines.append(f"{f}\t3\t5.0\t{0.1 * k:.2f}")
    path = _write(tmp_path / "biwi_eth.txt", lines)
    table = read_sgan_file(path)
    # starts 0..4; ped 2 is complete for starts 0, 1, 2 only; windows need >= 2 pedestrians
    b = sgan_windows(table, stride=1)
    assert b.num_windows == 3 and b.num_agents == 6
    assert sorted(b.start_frame.tolist()) == [0, 0, 10, 10, 20, 20]
    assert sgan_windows(table, stride=2).num_agents == 4  # starts 0, 2
    assert sgan_windows(table, stride=1, min_agents=1).num_agents == 8  # + ped 1 at 3, 4
    # neighbours of ped 1 in window 0: ped 2 at every frame, ped 3 from frame 5 on
    w0 = b.select((b.start_frame == 0) & (b.track_id == 1))
    assert w0.neighbour_counts().tolist() == [[1] * 5 + [2] * 15]
    assert b.units == "m" and b.scene_names == ("eth",)


def test_sgan_real_counts(data_root: Path) -> None:
    # Social-GAN / Social-STGCNN test sequence counts with stride 1
    for fold, windows in (("eth", 70), ("hotel", 301), ("zara1", 602)):
        b = load_sgan(data_root, fold, "test", with_neighbours=False)
        assert b.num_windows == windows, fold


def test_homography_round_trip(data_root: Path) -> None:
    for fold in ("eth", "hotel", "zara1"):
        b = load_sgan(data_root, fold, "test", with_neighbours=False)
        h = load_homography(b.scene_names[0], data_root)
        world = b.positions.reshape(-1, 2).numpy().astype(np.float64)
        back = h.pixel_to_world(h.world_to_pixel(world))
        assert np.abs(back - world).max() < 1e-3
        # torch path agrees with numpy
        tp = h.world_to_pixel(torch.as_tensor(world))
        np.testing.assert_allclose(tp.numpy(), h.world_to_pixel(world), atol=1e-9)


def test_sgan_to_pixels(data_root: Path) -> None:
    import cv2

    m = load_sgan(data_root, "zara1", "test")
    p = sgan_to_pixels(m, data_root)
    assert p.units == "px" and p.num_edges == m.num_edges
    # the agents' velocities stay backward differences in pixels
    torch.testing.assert_close(
        p.neighbour_velocities[p.neighbour_is_predicted],
        p.velocities[
            p.neighbour_index[p.neighbour_is_predicted], p.neighbour_frame[p.neighbour_is_predicted]
        ],
        atol=1e-2,
        rtol=1e-4,
    )
    mask = cv2.imread(str(data_root / "eth_ucy/maps/zara1/oracle.png"), cv2.IMREAD_UNCHANGED)
    if mask.ndim == 3:
        mask = mask[..., 0]
    xy = p.positions.reshape(-1, 2).numpy()
    col, row = np.floor(xy[:, 0]).astype(int), np.floor(xy[:, 1]).astype(int)
    assert (mask[row, col] > 0).mean() > 0.95  # README: 99.6 % of zara1 points are walkable


# ------------------------------------------------------------------ errors


def _err(fn, *args) -> str:
    with pytest.raises(DatasetError) as exc:
        fn(*args)
    assert isinstance(exc.value, ValueError)
    return str(exc.value)


def test_error_malformed_line(tmp_path: Path) -> None:
    p = _write(tmp_path / "gates_9.txt", ["0 1 1.0 2.0", "12 1 1.0 2.0", "24 1 1.0"])
    msg = _err(read_trajnet_file, p, 0.05)
    assert "gates_9.txt" in msg and "line 3" in msg and "fix:" in msg
    p = _write(tmp_path / "biwi_hotel.txt", ["0\t1\t1.0\t2.0", "10\t1\tabc\t2.0"])
    msg = _err(read_sgan_file, p)
    assert "biwi_hotel.txt" in msg and "line 2" in msg and "abc" in msg
    rows = ['0 1 2 3 4 0 0 0 0 "Pedestrian"', '0 1 2 3 4 1 0 0 0 "Alien"']
    p = _write(tmp_path / "quad_9.txt", rows)
    msg = _err(read_raw_file, p)
    assert "quad_9.txt" in msg and "line 2" in msg and "Pedestrian" in msg


def test_error_empty_file(tmp_path: Path) -> None:
    p = tmp_path / "crowds_zara01.txt"
    p.write_text("\n  \n")
    msg = _err(read_sgan_file, p)
    assert "crowds_zara01.txt" in msg and "line 1" in msg and "empty" in msg


def test_error_missing_path(tmp_path: Path) -> None:
    msg = _err(read_trajnet_file, tmp_path / "nope.txt", 0.05)
    assert "nope.txt" in msg and "not found" in msg
    msg = _err(read_nsp_pickle, tmp_path / "train.pickle")
    assert "train.pickle" in msg


def test_error_duplicate_rows(tmp_path: Path) -> None:
    p = _write(
        tmp_path / "students003.txt",
        ["0\t1\t1.0\t2.0", "0\t2\t1.0\t2.0", "10\t1\t1.0\t2.0", "10\t1\t1.5\t2.0"],
    )
    msg = _err(read_sgan_file, p)
    assert "students003.txt" in msg and "line 4" in msg and "duplicate" in msg
    assert "line 3" in msg  # names the first occurrence too


def test_error_frames_out_of_order(tmp_path: Path) -> None:
    rows = ["0\t1\t1.0\t2.0", "20\t1\t1.0\t2.0", "10\t2\t1.0\t2.0"]
    p = _write(tmp_path / "uni_examples.txt", rows)
    msg = _err(read_sgan_file, p)
    assert "uni_examples.txt" in msg and "line 3" in msg and "out of order" in msg
    p = _write(tmp_path / "little_9.txt", ["0 4 1.0 2.0", "24 4 1.0 2.0", "12 4 1.0 2.0"])
    msg = _err(read_trajnet_file, p, 0.05)
    assert "little_9.txt" in msg and "line 3" in msg and "out of order" in msg


def test_error_bad_frame_grid(tmp_path: Path) -> None:
    p = _write(tmp_path / "hyang_99.txt", ["0 4 1.0 2.0", "13 4 1.0 2.0"])
    msg = _err(read_trajnet_file, p, 0.05)
    assert "line 2" in msg and "multiple of 12" in msg


def test_error_missing_data_root(tmp_path: Path) -> None:
    # an existing but empty data root: the pickle is named in the error
    with pytest.raises(DatasetError, match="test.pickle"):
        load_nsp_split(tmp_path, "test", cache=False)
    # a data root that does not exist: still a DatasetError (and a FileNotFoundError)
    with pytest.raises(DatasetError, match="nowhere") as exc:
        load_sgan(tmp_path / "nowhere", "eth", "test")
    assert isinstance(exc.value, FileNotFoundError)
