"""Evaluation: sparse collision rates (per window, per video), ETH/UCY scoring in metres through
the homographies, and ``nsp-env evaluate --dataset eth_ucy | trajnet``."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import pytest
import torch

from nsp_env.cli import main
from nsp_env.evaluation.metrics import video_collision_rate, window_collision_rate, window_pairs
from nsp_env.evaluation.scoring import Collision, Row
from nsp_env.models.checkpoint import save_nsp
from nsp_env.models.config import NSPConfig
from nsp_env.models.cvae import AlphaCVAE
from nsp_env.models.networks import NSPModel


# -- collision rates -----------------------------------------------------------------------------
def _naive_window(traj: torch.Tensor, window: torch.Tensor, threshold: float) -> tuple[int, int]:
    m = pairs = 0
    for i, j in itertools.combinations(range(len(window)), 2):
        if window[i] == window[j]:
            pairs += 1
            m += bool(torch.linalg.vector_norm(traj[i] - traj[j], dim=-1).min() < threshold)
    return m, pairs


def _naive_video(traj, window, video, ped, threshold) -> tuple[int, int]:
    people = {}
    for row in range(len(window)):
        key = (int(video[row]), int(ped[row]) if ped[row] >= 0 else ("row", row))
        people.setdefault(key, len(people))
    person = [
        people[(int(video[r]), int(ped[r]) if ped[r] >= 0 else ("row", r))]
        for r in range(len(window))
    ]
    hits = set()
    for i, j in itertools.combinations(range(len(window)), 2):
        close = torch.linalg.vector_norm(traj[i] - traj[j], dim=-1).min() < threshold
        if window[i] == window[j] and person[i] != person[j] and close:
            hits.add(frozenset((person[i], person[j])))
    per_video = {}
    for v, _ in people:
        per_video[v] = per_video.get(v, 0) + 1
    return len(hits), sum(n * (n - 1) // 2 for n in per_video.values())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sparse_collision_rates_match_naive_reference(seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    a = 90
    window = torch.randint(0, 25, (a,), generator=g)  # unsorted, with singletons and gaps
    video = window // 7
    ped = torch.randint(-1, 30, (a,), generator=g)
    traj = torch.rand(a, 12, 2, generator=g) * 10
    for threshold in (0.5, 2.0):
        assert window_collision_rate(traj, window, threshold) == _naive_window(
            traj, window, threshold
        )
        assert video_collision_rate(traj, window, video, threshold, ped) == _naive_video(
            traj, window, video, ped, threshold
        )
    i, j = window_pairs(window)
    got = {tuple(sorted(p)) for p in zip(i.tolist(), j.tolist(), strict=True)}
    want = {(x, y) for x, y in itertools.combinations(range(a), 2) if window[x] == window[y]}
    assert got == want and len(got) == i.numel()


def test_collision_rate_edge_cases() -> None:
    assert window_collision_rate(torch.zeros(0, 12, 2), torch.zeros(0, dtype=torch.long), 1) == (
        0,
        0,
    )
    one = torch.zeros(1, 12, 2)
    assert window_collision_rate(one, torch.tensor([3]), 1.0) == (0, 0)
    singles = torch.zeros(3, 12, 2)  # coincident but never in one window
    assert window_collision_rate(singles, torch.tensor([0, 1, 2]), 1.0) == (0, 0)
    ids = torch.tensor([0, 1, 2])
    assert video_collision_rate(singles, ids, torch.zeros(3, dtype=torch.long), 1.0) == (0, 3)


def test_video_grouping_hand_made() -> None:
    """Video 0: pedestrians 1, 2, 3 (N = 3, 3 pairs); 1 and 2 collide in both of their
    overlapping windows (one pair); 3 shares a window with them but stays away. Video 1:
    pedestrian 1 (another person than video 0's 1), 5 and two unknown tracks (N = 4, 6 pairs);
    1-5 collide, so do the two unknowns. Per video: 3 of 9; per window: 4 of 6 pairs."""
    rows = [  # (video, window, ped, position)
        (0, 0, 1, [0.0, 0.0]),
        (0, 0, 2, [0.1, 0.0]),
        (0, 1, 1, [0.0, 0.0]),
        (0, 1, 2, [0.0, 0.2]),
        (0, 1, 3, [50.0, 0.0]),
        (1, 2, 1, [50.0, 0.0]),  # where video 0's pedestrian 3 is: other window, no pair
        (1, 2, 5, [50.0, 0.3]),
        (1, 3, -1, [7.0, 7.0]),
        (1, 3, -1, [7.0, 7.1]),
    ]
    video = torch.tensor([r[0] for r in rows])
    window = torch.tensor([r[1] for r in rows])
    ped = torch.tensor([r[2] for r in rows])
    traj = torch.tensor([r[3] for r in rows])[:, None].repeat(1, 12, 1)
    assert video_collision_rate(traj, window, video, 0.4, ped) == (3, 9)
    assert window_collision_rate(traj, window, 0.4) == (4, 6)
    # Without pedestrian ids every row is its own pedestrian: video 0 has 5, video 1 has 4.
    assert video_collision_rate(traj, window, video, 0.4) == (4, 10 + 6)


def test_average_over_folds() -> None:
    from nsp_env.evaluation.eth_ucy import average_over_folds

    def row(method: str, ade: float, rate: float, m: int) -> Row:
        col = (Collision("window", 0.4, "m", m, 100, rate),)
        return Row(method, "GT", ade, 2 * ade, "m", col, None)

    per_fold = {
        "zara1": [row("a", 0.1, 0.02, 2), row("b", 1.0, 0.0, 0)],
        "hotel": [row("a", 0.3, 0.04, 4)],
    }
    (avg,) = average_over_folds(per_fold)  # "b" is missing in hotel: left out
    assert avg.method == "a" and avg.ade == pytest.approx(0.2) and avg.fde == pytest.approx(0.4)
    assert avg.collisions[0].rate == pytest.approx(0.03) and avg.collisions[0].colliding == 6
    assert avg.paper is None  # the paper's AVG is over all five folds


def test_table_compares_paper_rate_with_ground_truth_in_each_grouping() -> None:
    """Every paper R_col sits beside our rate and the ground truth's, grouping by grouping."""
    from nsp_env.evaluation.scoring import format_table

    def row(method: str, window: float, video: float, paper: float | None) -> Row:
        col = (
            Collision("window", 30.0, "px", 1, 100, window),
            Collision("video", 30.0, "px", 1, 1000, video),
        )
        return Row(method, "Y-net 20", 1.0, 2.0, "px", col, None, paper)

    rows = [row("ground truth", 0.0508, 0.00118, None), row("NSP", 0.046, 0.0011, 0.0042)]
    table = format_table(rows, "t")
    header = table.splitlines()[2]
    assert "R_col per window 2r=30 px" in header and "R_col per video 2r=30 px" in header
    assert "paper R_col (Tab. 3, grouping unstated)" in header
    (note,) = [line for line in table.splitlines() if line.startswith("Paper R_col for NSP")]
    assert "0.42 % (grouping unstated)" in note
    assert "4.60 % per window 2r=30 px (ground truth 5.08 %)" in note
    assert "0.11 % per video 2r=30 px (ground truth 0.12 %)" in note
    # No paper rate, no comparison sentence.
    assert "Paper R_col for" not in format_table(rows[:1], "t")


# -- ETH/UCY in metres ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def zara1(data_root: Path):
    from nsp_env.training.data import first_windows, load_eth_ucy_test

    batch, fields = load_eth_ucy_test("zara1", data_root)
    return first_windows(batch, 60), fields


@pytest.mark.data
@pytest.mark.parametrize("fold", ["eth", "zara1"])  # eth: a (row, col) homography
def test_metres_round_trip(fold: str, data_root: Path) -> None:
    from nsp_env.datasets.sgan import load_sgan, sgan_to_pixels
    from nsp_env.evaluation.eth_ucy import metre_scoring, pixels_to_metres
    from nsp_env.evaluation.scoring import score

    metres = load_sgan(data_root, fold, "test", with_neighbours=False)
    metres = metres.select(torch.arange(min(400, metres.num_agents)))
    px = sgan_to_pixels(metres, data_root)
    assert px.units == "px" and not torch.allclose(px.positions, metres.positions)
    back = pixels_to_metres(px.positions, px, data_root)
    torch.testing.assert_close(back, metres.positions, atol=1e-4, rtol=0)
    row = score("ground truth", "-", px.positions[None, :, 8:], px, metre_scoring(px, fold))
    assert row.units == "m" and row.ade == 0.0 and row.fde == 0.0
    shifted = px.positions[None, :, 8:] + torch.tensor([3.0, 4.0])  # 5 px off, in metres > 0
    assert score("x", "-", shifted, px, metre_scoring(px, fold)).ade > 0.0


@pytest.mark.data
def test_evaluate_eth_ucy_untrained_model_on_a_subset(zara1) -> None:
    from nsp_env.evaluation.eth_ucy import evaluate_eth_ucy

    batch, fields = zara1
    torch.manual_seed(0)
    config = NSPConfig.for_dataset("zara1")
    model, cvae = NSPModel(config).eval(), AlphaCVAE(config).eval()
    rows = evaluate_eth_ucy(batch, fields, model, model, cvae, ultra_candidates=3)
    by_name = {r.method: r for r in rows}
    assert list(by_name)[:3] == ["ground truth", "constant velocity", "straight line to goal"]
    assert {
        "NSP goal attraction only",
        "NSP-SFM deterministic",
        "NSP-SFM + CVAE (random z)",
    } <= set(by_name)
    for r in rows:
        assert r.units == "m" and r.goals in ("-", "none", "GT")
        assert torch.isfinite(torch.tensor([r.ade, r.fde])).all()
        assert [c.label for c in r.collisions] == ["per window 2r=0.4 m", "per video 2r=0.4 m"]
        assert all(0.0 <= c.rate <= 1.0 and c.pairs > 0 for c in r.collisions)
    gt = by_name["ground truth"]
    assert gt.ade == 0.0 and gt.fde == 0.0
    assert 0.1 < by_name["constant velocity"].ade < 2.0  # metres, not pixels
    assert by_name["NSP-SFM deterministic"].paper == (0.16, 0.27)  # spec 9.1, zara1
    assert by_name["NSP-SFM deterministic"].paper_collision == 0.0  # spec 9.3, zara1
    with pytest.raises(ValueError, match="no Y-net goals"):
        evaluate_eth_ucy(batch, fields, model, goal_source="ynet")


# -- the CLI ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_checkpoint(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    config = NSPConfig.for_dataset("zara1")
    path = tmp_path_factory.mktemp("ckpt") / "zara1.safetensors"
    return save_nsp(path, NSPModel(config), AlphaCVAE(config), card={"note": "untrained"})


def _cli(capsys, *args: str) -> tuple[int, str, str]:
    threads = torch.get_num_threads()  # main() sets it for the whole process
    try:
        code = main(["--threads", "1", "evaluate", *args])
    except SystemExit as exit_info:
        code = exit_info.code
    finally:
        torch.set_num_threads(threads)
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.data
def test_cli_evaluate_eth_ucy_fold(capsys, small_checkpoint: Path, data_root: Path) -> None:
    common = ["--dataset", "eth_ucy", "--fold", "zara1", "--subset", "50", "--data", str(data_root)]
    code, out, err = _cli(capsys, *common, "--checkpoint", str(small_checkpoint), "--json")
    assert code == 0, err
    report = json.loads(out)
    fold = report["folds"]["zara1"]
    assert report["units"] == "m" and fold["agents"] >= 50
    rows = {r["method"]: r for r in fold["rows"]}
    assert rows["ground truth"]["ade"] == 0.0 and "NSP-SFM deterministic" in rows
    code, out, err = _cli(capsys, *common, "--checkpoint", str(small_checkpoint))
    assert code == 0, err
    assert "DIAGNOSTIC with the ground-truth goal" in out and "ADE m" in out
    assert "R_col per window 2r=0.4 m" in out and "R_col per video 2r=0.4 m" in out
    assert "| NSP-SFM deterministic | GT |" in out and "0.16 / 0.27" in out


@pytest.mark.data
def test_cli_evaluate_all_folds_average(
    capsys, monkeypatch, small_checkpoint: Path, data_root: Path
) -> None:
    """--fold all with a {fold} pattern: one table per fold and the average (two small folds
    here; the five real ones take minutes)."""
    import nsp_env.cli.evaluate

    monkeypatch.setattr(nsp_env.cli.evaluate, "EVALUATE_FOLDS", ("zara1", "hotel"))
    pattern = str(small_checkpoint).replace("zara1", "{fold}")
    (small_checkpoint.parent / "hotel.safetensors").write_bytes(small_checkpoint.read_bytes())
    code, out, err = _cli(
        capsys,
        "--dataset",
        "eth_ucy",
        "--fold",
        "all",
        "--subset",
        "20",
        "--checkpoint",
        pattern,
        "--data",
        str(data_root),
    )
    assert code == 0, err
    assert "ETH/UCY zara1 test" in out and "ETH/UCY hotel test" in out
    assert "ETH/UCY average over 2 folds" in out
    assert "not the hotel fold" in err  # a zara1 model on hotel is flagged


def test_cli_evaluate_errors(capsys, small_checkpoint: Path, tmp_path: Path) -> None:
    ckpt = str(small_checkpoint)
    cases = [
        (["--dataset", "eth_ucy", "--checkpoint", ckpt], "needs a fold"),
        (["--dataset", "eth_ucy", "--fold", "zara1", "--goals", "ynet"], "no Y-net goals"),
        (["--dataset", "trajnet", "--goals", "ynet"], "no Y-net goals"),
        (["--dataset", "eth_ucy", "--fold", "all", "--checkpoint", ckpt], "{fold}"),
        (["--fold", "zara1"], "only for --dataset eth_ucy"),
        (
            [
                "--dataset",
                "eth_ucy",
                "--fold",
                "zara1",
                "--checkpoint",
                str(tmp_path / "x.safetensors"),
            ],
            "does not exist",
        ),
        (
            [
                "--dataset",
                "eth_ucy",
                "--fold",
                "all",
                "--checkpoint",
                str(tmp_path / "{fold}.safetensors"),
            ],
            "does not exist",
        ),
        (["--dataset", "eth_ucy", "--fold", "nowhere"], "invalid choice"),
    ]
    for args, message in cases:
        code, _, err = _cli(capsys, *args)
        assert code == 2, (args, err)
        assert message in err and "usage:" in err and "Traceback" not in err, (args, err)


SHIPPED_SDD = Path(__file__).resolve().parent.parent / "nsp_env" / "checkpoints" / "sdd.safetensors"


@pytest.mark.data
@pytest.mark.skipif(not SHIPPED_SDD.is_file(), reason="the SDD checkpoint is not shipped yet")
def test_cli_evaluate_trajnet(capsys, data_root: Path) -> None:
    code, out, err = _cli(
        capsys, "--dataset", "trajnet", "--subset", "40", "--json", "--data", str(data_root)
    )
    assert code == 0, err
    report = json.loads(out)
    px = {r["method"]: r for r in report["rows_px"]}
    m = {r["method"]: r for r in report["rows_m"]}
    assert px["ground truth"]["ade"] == 0.0 and m["ground truth"]["ade"] == 0.0
    ratio = m["constant velocity"]["ade"] / px["constant velocity"]["ade"]
    assert 0.02 < ratio < 0.06  # metres per pixel of SDD videos
    assert report["goals"] == "gt" and px["NSP-SFM deterministic"]["goals"] == "GT"
