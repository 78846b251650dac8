"""NSP networks, checkpoints, window rollouts and evaluation: shapes, bounds, round trips, golden
numbers on the real NSP SDD test windows."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from nsp_env.models.checkpoint import SCHEMA_VERSION, CheckpointError, load_nsp, save_nsp
from nsp_env.models.config import NSPConfig
from nsp_env.models.crowd_model import NSPCrowdModel
from nsp_env.models.cvae import AlphaCVAE
from nsp_env.models.networks import NSPModel
from nsp_env.models.window_rollout import FixedTheta, Forces, rollout_windows


@pytest.fixture(scope="module")
def model() -> NSPModel:
    torch.manual_seed(0)
    return NSPModel(NSPConfig.for_dataset("sdd"))


def test_network_shapes_and_bounds(model: NSPModel) -> None:
    a = 37
    state = model.goal.encoder.initial_state(a, torch.zeros(1))
    for _ in range(3):
        state = model.goal.encoder(torch.randn(a, 2) * 100, torch.randn(a, 2) * 30, state)
    tau = model.goal.tau(state, torch.randn(a, 2) * 300)
    assert tau.shape == (a,)
    assert (tau > 0.4).all() and (tau < 1.4).all()  # sigmoid + 0.4 (spec 2.1)
    col = model.collision.encoder.initial_state(a, torch.zeros(1))
    agent = torch.randint(a, (90,))
    k = model.collision.k(col, agent, torch.randn(90, 4) * 50)
    assert k.shape == (90,) and (k > 0).all() and (k < 100).all()  # 100 sigmoid (SDD)
    assert float(model.k_env) == 65.0
    eth = NSPModel(NSPConfig.for_dataset("eth"))
    assert eth.config.k_a == 50.0 and eth.config.tau_b == 0.1 and eth.config.r_col == 75.0


def test_cvae_shapes_and_seeded_sampling() -> None:
    cvae = AlphaCVAE(NSPConfig())
    history = torch.cumsum(torch.randn(20, 8, 2), 1)
    alpha_hat, mu, logvar = cvae(history, torch.randn(20, 2))
    assert alpha_hat.shape == (20, 2) and mu.shape == (20, 16) and logvar.shape == (20, 16)
    a = cvae.sample(history, torch.Generator().manual_seed(1))
    b = cvae.sample(history, torch.Generator().manual_seed(1))
    c = cvae.sample(history, torch.Generator().manual_seed(2))
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_checkpoint_round_trip(tmp_path: Path, model: NSPModel) -> None:
    cvae = AlphaCVAE(model.config)
    path = save_nsp(tmp_path / "m.safetensors", model, cvae, card={"note": "test"})
    loaded, loaded_cvae, card = load_nsp(path)
    assert card == {"note": "test"}
    assert loaded.config == model.config
    for a, b in zip(model.state_dict().values(), loaded.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert loaded_cvae is not None
    assert not list(tmp_path.glob(".m.safetensors.*"))  # no temporary file left behind


def test_checkpoint_errors(tmp_path: Path, model: NSPModel) -> None:
    with pytest.raises(CheckpointError, match="does not exist"):
        load_nsp(tmp_path / "missing.safetensors")
    path = save_nsp(tmp_path / "m.safetensors", model)
    data = path.read_bytes()
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_nsp(truncated)
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError, match="not a safetensors checkpoint"):
        load_nsp(garbage)
    pickled = tmp_path / "evil.pt"
    torch.save({"x": 1}, pickled)
    with pytest.raises(CheckpointError):
        load_nsp(pickled)

    from safetensors.torch import load_file, save_file

    tensors = load_file(str(path))
    header = json.loads(path.read_bytes()[8 : 8 + int.from_bytes(data[:8], "little")])
    meta = header["__metadata__"]
    wrong_version = tmp_path / "v99.safetensors"
    save_file(tensors, str(wrong_version), metadata={**meta, "schema_version": "99"})
    with pytest.raises(CheckpointError, match=f"version 99.*reads version {SCHEMA_VERSION}"):
        load_nsp(wrong_version)
    config = json.loads(meta["config"])
    config["hidden_dim"] = 128
    mismatch = tmp_path / "mismatch.safetensors"
    save_file(tensors, str(mismatch), metadata={**meta, "config": json.dumps(config)})
    with pytest.raises(CheckpointError, match="do not match the architecture"):
        load_nsp(mismatch)


def test_crowd_model_drives_the_simulator(model: NSPModel) -> None:
    from nsp_env.env import CrowdConfig, CrowdSimulator
    from nsp_env.scenes import load_scene

    def run(seed: int) -> torch.Tensor:
        sim = CrowdSimulator(
            load_scene("plaza"),
            CrowdConfig(n_agents=30),
            crowd_model=NSPCrowdModel(model),
            force_config=model.config.force_config(max_desired_speed=2.5 / 0.04),
        )
        sim.reset(seed=seed)
        for _ in range(30):  # past the 12-step receding-window re-warm
            outcome = sim.step()
            tau = outcome.physics.parameters.tau
            assert ((tau > 0.4) & (tau < 1.4)).all()
        return sim.state.position

    a, b = run(0), run(0)
    assert torch.isfinite(a).all() and torch.equal(a, b)


# -- on the real NSP SDD test windows ----------------------------------------------------------
@pytest.fixture(scope="module")
def sdd_test(data_root: Path):
    from nsp_env.datasets import load_nsp_split
    from nsp_env.training.data import sdd_fields

    batch = load_nsp_split(data_root, "test")
    return batch, sdd_fields(batch, data_root)


@pytest.mark.data
def test_golden_baselines_on_nsp_test(sdd_test) -> None:
    """The data README's reference numbers, reproduced: constant velocity 16.07 / 31.90 and the
    straight line to the best of 20 Y-net goals 6.79 / 10.68 (px)."""
    from nsp_env.evaluation.sdd import evaluate_sdd

    batch, fields = sdd_test
    rows = {r.method: r for r in evaluate_sdd(batch, fields, model=None)}
    cv, line = rows["constant velocity"], rows["straight line to goal"]
    assert cv.ade == pytest.approx(16.07, abs=0.01) and cv.fde == pytest.approx(31.90, abs=0.01)
    assert line.ade == pytest.approx(6.79, abs=0.01) and line.fde == pytest.approx(10.68, abs=0.01)
    sf = rows["social force k=25 (hand-tuned)"]
    assert 6.5 < sf.ade < 9.0  # the paper: 8.32 / 10.97 (our F_env geometry differs)


@pytest.mark.data
def test_training_step_lowers_the_loss(sdd_test) -> None:
    batch, fields = sdd_test
    sub = batch.select(batch.window_id <= batch.window_id[200])
    torch.manual_seed(0)
    model = NSPModel(NSPConfig.for_dataset("sdd"))
    optimiser = torch.optim.Adam([*model.collision.parameters(), model.k_env], lr=1e-3)
    losses = []
    for _ in range(12):
        pred = rollout_windows(model, sub, fields=fields, teacher_forced=True)
        loss = torch.nn.functional.mse_loss(pred, sub.positions[:, 8:])
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(float(loss))
    assert losses[-1] < losses[0]


@pytest.mark.data
def test_fixed_theta_rollout_matches_goal_only_physics(sdd_test) -> None:
    """With F_col and F_env off and constant tau, the rollout is the closed-form relaxation."""
    batch, _ = sdd_test
    sub = batch.select(torch.arange(50))
    pred = rollout_windows(
        FixedTheta(0.5, 0.0, 0.0), sub, forces=Forces(False, False), config=NSPConfig()
    )
    p, v = sub.positions[:, 7].clone(), sub.velocities[:, 7].clone()
    goal = sub.goals_oracle
    for step, t in enumerate(range(7, 19)):
        v_des = (goal - p) / ((19 - t) * 0.4)
        v = v + 0.4 * (v_des - v) / 0.5
        p = p + 0.4 * v
        torch.testing.assert_close(pred[:, step], p, rtol=1e-5, atol=1e-3)


CHECKPOINT_DIR = Path(__file__).resolve().parent.parent / "nsp_env" / "checkpoints"


@pytest.mark.data
@pytest.mark.parametrize("name", ["sdd", "sdd_crowd"])
def test_shipped_sdd_checkpoint_reproduces_its_model_card(sdd_test, name: str) -> None:
    """The card's golden subset (first windows of the NSP test set, Y-net goals, best of 20,
    deterministic NSP-SFM) is recomputed from the shipped file."""
    from nsp_env.evaluation.sdd import evaluate_sdd
    from nsp_env.training.data import first_windows, sdd_fields

    path = CHECKPOINT_DIR / f"{name}.safetensors"
    if not path.is_file():
        pytest.skip(f"the {name} checkpoint is not shipped yet")
    model, cvae, card = load_nsp(path)
    assert cvae is not None and card["name"] == name
    golden = card["golden_subset"]
    batch, _ = sdd_test
    subset = first_windows(batch, golden["first_agents"])
    assert subset.num_agents == golden["agents"]
    rows = evaluate_sdd(subset, sdd_fields(subset), model, goal_source="ynet")
    row = next(r for r in rows if r.method == "NSP-SFM deterministic")
    assert row.ade == pytest.approx(golden["ade_px"], abs=1e-3)
    assert row.fde == pytest.approx(golden["fde_px"], abs=1e-3)


@pytest.mark.data
@pytest.mark.parametrize("fold", ["eth", "hotel", "zara1", "zara2"])  # univ: 24k windows, slow
def test_shipped_eth_ucy_checkpoints_reproduce_their_model_cards(fold: str, data_root) -> None:
    """Each fold's card: spec 9.6 hyperparameters of that fold, and its golden subset (first
    test windows, ground-truth goal, deterministic NSP-SFM, metres) recomputed from the file."""
    from nsp_env.evaluation.eth_ucy import evaluate_eth_ucy
    from nsp_env.models.registry import resolve_checkpoint
    from nsp_env.training.data import first_windows, load_eth_ucy_test

    model, cvae, card = load_nsp(resolve_checkpoint(f"eth_ucy_{fold}"))
    assert card["name"] == f"eth_ucy_{fold}" and card["fold"] == fold
    assert model.config.dataset == fold and model.config.r_col == 75.0
    golden = card["golden_subset"]
    batch, fields = load_eth_ucy_test(fold)
    subset = first_windows(batch, golden["first_agents"])
    assert subset.num_agents == golden["agents"]
    rows = evaluate_eth_ucy(subset, fields, model, fold=fold)
    row = next(r for r in rows if r.method == "NSP-SFM deterministic")
    assert row.units == "m"
    assert row.ade == pytest.approx(golden["ade_m"], abs=1e-4)
    assert row.fde == pytest.approx(golden["fde_m"], abs=1e-4)


@pytest.mark.data
@pytest.mark.parametrize("name", ["goals_sdd", "goals_unet_sdd"])
def test_shipped_sdd_goal_sampler_reproduces_its_model_card(sdd_test, data_root, name) -> None:
    """The card's test best-of-20 goal error, recomputed from the shipped file with the card's
    seed, on all NSP SDD test windows (either sampler takes seconds)."""
    from nsp_env.goals import GoalSampler, best_of_k_goal_error
    from nsp_env.goals.training import SIGMA_GRID, VALIDATION_SEED, protocol_goals, scenes_of

    batch, _ = sdd_test
    sampler = GoalSampler.from_checkpoint(name, scenes_of(batch, "sdd", data_root))
    if name == "goals_sdd":  # the CVAE's z sigma is chosen on validation
        assert sampler.model.config.sample_sigma in SIGMA_GRID
    # Both sample anywhere on the map for best-of-20 (chosen on validation, docs/goals.md).
    assert not sampler.model.config.best_of_k_walkable
    goals = protocol_goals(sampler, batch, VALIDATION_SEED)
    error = float(best_of_k_goal_error(goals, batch.goals_oracle).mean())
    assert error == pytest.approx(sampler.card["test_best_of_20_goal_error_px"], abs=1e-3)


@pytest.mark.data
@pytest.mark.parametrize("fold", ["eth", "hotel", "zara1", "zara2"])
def test_shipped_eth_ucy_goal_sampler_reproduces_its_model_card(data_root, fold) -> None:
    """A fold sampler's card: its test best-of-20 goal error in px and in metres, recomputed
    with walkable goals (every fold chose them on validation). univ is left out: its 24,334 test
    windows take about 50 s to sample (measured, 2 threads).

    The tolerance is the spread between CPUs, not within one: the cards were written on an
    Intel host with AMX, and on an AMD host with AVX2 only the same code and seed gave 9.781
    against 9.739 px (eth), 9.489 / 9.483 (hotel), 13.659 / 13.655 (zara1) and 10.861 / 10.864
    (zara2). The kernels round float32 differently; k-means and the move to the nearest walkable
    candidate are discrete steps that turn those last-bit differences into different goals for
    a few pedestrians. On one machine the goals are bitwise reproducible (checked here)."""
    from nsp_env.evaluation.eth_ucy import pixels_to_metres
    from nsp_env.goals import GoalSampler, best_of_k_goal_error
    from nsp_env.goals.training import VALIDATION_SEED, protocol_goals, scenes_of
    from nsp_env.training.data import load_eth_ucy_test

    batch, _ = load_eth_ucy_test(fold)
    sampler = GoalSampler.from_checkpoint(
        f"goals_eth_ucy_{fold}", scenes_of(batch, "eth_ucy", data_root)
    )
    assert sampler.model.config.best_of_k_walkable
    goals = protocol_goals(sampler, batch, VALIDATION_SEED)
    card = sampler.card
    error = float(best_of_k_goal_error(goals, batch.goals_oracle).mean())
    assert torch.equal(goals, protocol_goals(sampler, batch, VALIDATION_SEED))
    assert error == pytest.approx(card["test_best_of_20_goal_error_px"], rel=1e-2)
    goals_m = pixels_to_metres(goals[:, :, None], batch, data_root)[:, :, 0]
    truth_m = pixels_to_metres(batch.goals_oracle[:, None], batch, data_root)[:, 0]
    metres = float(best_of_k_goal_error(goals_m, truth_m).mean())
    assert metres == pytest.approx(card["test_best_of_20_goal_error_m"], rel=1e-2)


def test_nsp_on_an_eth_ucy_map_is_the_fold_that_held_it_out() -> None:
    """``"nsp"`` picks the ETH/UCY fold whose test scene the map shows, else the SDD crowd model."""
    import dataclasses

    from nsp_env.crowd_models import default_nsp_checkpoint
    from nsp_env.scenes import load_scene

    plaza = load_scene("plaza")
    named = {
        name: dataclasses.replace(plaza, name=name)
        for name in ("eth_ucy/zara2", "eth_ucy/students003", "eth_ucy/zara3", "sdd/coupa_0")
    }
    assert default_nsp_checkpoint(named["eth_ucy/zara2"]) == "eth_ucy_zara2"
    assert default_nsp_checkpoint(named["eth_ucy/students003"]) == "eth_ucy_univ"
    # zara3 is in every fold's training data; SDD-scale maps get the crossing-trained SDD model
    assert default_nsp_checkpoint(named["eth_ucy/zara3"]) == "sdd_crowd"
    assert default_nsp_checkpoint(named["sdd/coupa_0"]) == "sdd_crowd"
    assert default_nsp_checkpoint(plaza) == "sdd_crowd"
