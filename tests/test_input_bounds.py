"""Issue 23's numbered input cases (1, 3, 5, 6, 7, 8, 10, 11, 12), issue 25 item 7's messages,
and the one error hierarchy. Each case failed on the main branch before the fix (a hang, a raw
library error, a NaN, a silent conversion or a gigabyte allocation) and is now refused with a
project error, fast. Everything is built in ``tmp_path``; no real data is read.
"""

from __future__ import annotations

import ast
import json
import re
import struct
import time
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

import nsp_env
from nsp_env import crowd_v0
from nsp_env.cli import main
from nsp_env.env import SpawnError, SpawnSampler
from nsp_env.errors import ConfigError, NSPEnvError, excerpt, hierarchy, hierarchy_table
from nsp_env.models import checkpoint as checkpoint_module
from nsp_env.models.checkpoint import CheckpointError, load_nsp, read_header, save_nsp
from nsp_env.models.config import NSPConfig
from nsp_env.models.networks import NSPModel
from nsp_env.scenes import SceneError, load_scene
from nsp_env.scenes.limits import MAX_MAP_PIXELS_ENV_VAR

REPO = Path(__file__).resolve().parent.parent
TINY = NSPConfig(embed_dim=4, hidden_dim=4, code_dim=2, decoder_dims=(4,))
#: Issue 23 item 1: 353 bytes that expand to 9**9 list items.
ALIAS_BOMB = (
    "map: [&a [lol,lol,lol,lol,lol,lol,lol,lol,lol], "
    + ", ".join(
        f"&{b} [{','.join(['*' + a] * 9)}]" for a, b in zip("abcdefgh", "bcdefghi", strict=True)
    )
    + "]\nmetres_per_pixel: 0.04\nlabels: {0: free}\n"
)


def write_scene(folder: Path, yaml_text: str, labels: np.ndarray | None = None) -> Path:
    if labels is not None:
        (folder / "map.png").write_bytes(cv2.imencode(".png", labels)[1].tobytes())
    path = folder / "scene.yaml"
    path.write_text(yaml_text)
    return path


def blank_png(width: int, height: int) -> bytes:
    """A valid all-zero 8-bit grey PNG, streamed (no width x height array in memory)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    packer = zlib.compressobj(9)
    row = bytes(width + 1)  # filter byte 0, then zeros
    idat = b"".join(packer.compress(row) for _ in range(height)) + packer.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


@pytest.fixture(scope="module")
def corridor_env():
    return crowd_v0.parallel_env(scene="corridor", n_agents=3, crowd_model="sf25")


@pytest.fixture
def tiny_checkpoint(tmp_path: Path) -> Path:
    torch.manual_seed(0)
    return save_nsp(tmp_path / "tiny.safetensors", NSPModel(TINY), card={"note": "test"})


def with_config(source: Path, out: Path, **changes) -> Path:
    meta = read_header(source)
    config = {**json.loads(meta["config"]), **changes}
    save_file(load_file(str(source)), str(out), metadata={**meta, "config": json.dumps(config)})
    return out


# -- 1: YAML alias bomb ----------------------------------------------------------------------
def test_yaml_alias_bomb_refused_fast(tmp_path: Path) -> None:
    path = write_scene(tmp_path, ALIAS_BOMB, np.zeros((30, 40), np.uint8))
    assert len(ALIAS_BOMB.encode()) == 353
    start = time.perf_counter()
    with pytest.raises(SceneError, match="expands to more than 100,000 YAML nodes") as info:
        load_scene(path)
    assert time.perf_counter() - start < 2.0  # was > 60 s and 1.8 GB
    assert len(str(info.value)) < 400  # the message quotes no value in full


def test_yaml_self_alias_and_deep_nesting_refused(tmp_path: Path) -> None:
    with pytest.raises(SceneError, match="nests deeper than 16 levels"):
        load_scene(write_scene(tmp_path, "map: &a [*a]\n"))
    with pytest.raises(SceneError, match="nests deeper than 16 levels"):
        load_scene(write_scene(tmp_path, "map: " + "[" * 40 + "]" * 40 + "\n"))


def test_yaml_file_size_bounded(tmp_path: Path) -> None:
    text = "metres_per_pixel: 0.04\n" + "# padding\n" * 120_000
    with pytest.raises(SceneError, match="above the 1,048,576-byte bound"):
        load_scene(write_scene(tmp_path, text))


def test_scene_messages_quote_bounded_excerpts(tmp_path: Path) -> None:
    labels = np.zeros((30, 40), np.uint8)
    text = (
        "map: map.png\nmetres_per_pixel: 0.04\nlabels: {0: free}\nspawn: '" + "x" * 50_000 + "'\n"
    )
    with pytest.raises(SceneError, match=r"spawn must be 'boundary'.*\.\.\.") as info:
        load_scene(write_scene(tmp_path, text, labels))
    assert len(str(info.value)) < 400


# -- 3: map size -----------------------------------------------------------------------------
def test_huge_map_refused_from_its_header(tmp_path: Path) -> None:
    (tmp_path / "map.png").write_bytes(blank_png(8000, 8000))  # 64 MP, a few KB on disk
    path = write_scene(tmp_path, "map: map.png\nmetres_per_pixel: 0.04\nlabels: {0: free}\n")
    start = time.perf_counter()
    with pytest.raises(SceneError, match=r"8000 x 8000 = 64,000,000 px, above the 16,777,216"):
        load_scene(path)
    assert time.perf_counter() - start < 1.0  # nothing decoded


def test_map_bound_can_be_raised_or_lowered(tmp_path: Path, monkeypatch) -> None:
    path = write_scene(
        tmp_path, "map: map.png\nmetres_per_pixel: 0.04\nlabels: {0: free}\n", np.zeros((30, 40))
    )
    monkeypatch.setenv(MAX_MAP_PIXELS_ENV_VAR, "1000")
    with pytest.raises(SceneError, match=f"above the 1,000 px bound.*{MAX_MAP_PIXELS_ENV_VAR}"):
        load_scene(path)
    assert load_scene(path, max_map_pixels=1200).width == 40  # the argument wins
    monkeypatch.setenv(MAX_MAP_PIXELS_ENV_VAR, "lots")
    with pytest.raises(SceneError, match="is not an integer"):
        load_scene(path)


# -- 5: huge finite reset values -------------------------------------------------------------
@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"positions_px": np.full((3, 2), 1e20)}, "positions_px has 3 points far outside"),
        ({"goals_px": np.full((3, 2), 1e30)}, "goals_px has 3 points far outside"),
        (
            {"velocities_px": np.full((3, 2), 1e20)},
            "velocities_px has speeds up to 5.657e\\+18 m/s",
        ),
        ({"histories_px": np.full((3, 8, 2), -1e9)}, "histories_px has 24 points far outside"),
    ],
)
def test_huge_reset_values_refused(corridor_env, options, message) -> None:
    with pytest.raises(ConfigError, match=message):
        corridor_env.reset(seed=0, options=options)


def test_reset_values_near_the_map_are_accepted(corridor_env) -> None:
    # The bound is the map grown by its size: goals a little off the map (tracks that leave
    # the frame) still load, and give finite observations and rewards.
    goals = np.array([[-100.0, 150.0], [1600.0, 150.0], [750.0, 590.0]])
    obs, _ = corridor_env.reset(seed=0, options={"goals_px": goals})
    _, rewards, *_ = corridor_env.step({a: np.zeros(2) for a in corridor_env.agents})
    assert all(np.isfinite(o).all() for o in obs.values())
    assert all(np.isfinite(r) for r in rewards.values())


# -- 6, 7, 8: checkpoints --------------------------------------------------------------------
@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("tau_a", float("nan"), r"tau_a = nan \(float\); expected a finite number"),
        ("dt", "0.4", r"dt = '0.4' \(str\); expected a finite number"),
        ("dataset", "mars", r"dataset = 'mars' \(str\); expected one of sdd, eth"),
        ("max_neighbours", True, r"max_neighbours = True \(bool\); expected an integer"),
        ("lambda_weak", 3.0, r"lambda_weak = 3.0 \(float\); expected a finite number in \[0.0"),
        ("decoder_dims", [4] * 20, "decoder_dims .*expected a list of 1 to 8 layer widths"),
    ],
)
def test_checkpoint_config_values_checked(tiny_checkpoint, tmp_path, field, value, message):
    bad = with_config(tiny_checkpoint, tmp_path / "bad.safetensors", **{field: value})
    with pytest.raises(CheckpointError, match=message):
        load_nsp(bad)


def test_checkpoint_deeply_nested_header(tmp_path: Path) -> None:
    body = b'{"__metadata__": {}, "x": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    path = tmp_path / "nested.safetensors"
    path.write_bytes(len(body).to_bytes(8, "little") + body)
    with pytest.raises(CheckpointError, match="nests deeper than 32 levels"):
        load_nsp(path)  # was a raw RecursionError


def test_checkpoint_deeply_nested_config_string(tiny_checkpoint, tmp_path) -> None:
    meta = {**read_header(tiny_checkpoint), "config": "[" * 5000 + "]" * 5000}
    save_file(load_file(str(tiny_checkpoint)), str(tmp_path / "c.safetensors"), metadata=meta)
    with pytest.raises(CheckpointError, match="entry 'config' nests deeper than 32"):
        load_nsp(tmp_path / "c.safetensors")


def test_checkpoint_shapes_checked_before_the_model_is_built(
    tiny_checkpoint, tmp_path, monkeypatch
) -> None:
    # A small file whose header claims hidden_dim 4096: the old loader built that model (GBs
    # at larger widths) before comparing shapes; now only a meta-device skeleton is built.
    built_on: list[str] = []
    real = checkpoint_module.NSPModel

    def recording(config):
        model = real(config)
        built_on.append(next(model.parameters()).device.type)
        return model

    monkeypatch.setattr(checkpoint_module, "NSPModel", recording)
    bad = with_config(tiny_checkpoint, tmp_path / "wide.safetensors", hidden_dim=4096)
    with pytest.raises(CheckpointError, match="tensors of the wrong shape.*for the config"):
        load_nsp(bad)
    assert built_on == ["meta"]


def test_checkpoint_header_size_bounded(tmp_path: Path) -> None:
    path = tmp_path / "big.safetensors"
    path.write_bytes((50_000_000).to_bytes(8, "little") + b"{" + b" " * 100)
    with pytest.raises(CheckpointError, match="above the 1,048,576-byte bound"):
        load_nsp(path)


# -- 10: seeds -------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [2**64, -1, 1.5, "3", True, np.float64(2.0)])
def test_bad_seeds_refused(corridor_env, seed) -> None:
    with pytest.raises(ConfigError, match="seed must be None or an integer 0 <= seed < 2"):
        corridor_env.reset(seed=seed)


def test_seed_range_ends_differ_and_numpy_ints_accepted(corridor_env) -> None:
    top, _ = corridor_env.reset(seed=2**64 - 1)
    zero, _ = corridor_env.reset(seed=0)
    same, _ = corridor_env.reset(seed=np.uint64(2**64 - 1))
    assert not np.array_equal(top["ped_0"], zero["ped_0"])
    assert np.array_equal(top["ped_0"], same["ped_0"])


def test_crowdnav_seeds_follow_the_same_rule() -> None:
    import gymnasium

    env = gymnasium.make("nsp_env/CrowdNav-v0", scene="corridor", n_background=2)
    with pytest.raises(ConfigError, match="seed must be None"):
        env.reset(seed=2**64)
    env.reset(seed=np.int64(3))  # gymnasium alone refuses numpy ints; the env converts them


# -- 11: mistyped inputs ---------------------------------------------------------------------
@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"positions_px": [["a", "b"]] * 3}, "positions_px must be a real numeric array"),
        ({"goals_px": [[1, 2], [3]]}, r"goals_px must be a real numeric array .*\(ragged\)"),
        ([1, 2], r"reset options must be None or a dict .*\[1, 2\] \(list\)"),
    ],
)
def test_mistyped_reset_options(corridor_env, options, message) -> None:
    with pytest.raises(ConfigError, match=message):
        corridor_env.reset(seed=0, options=options)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_agents": 2.5}, r"n_agents must be an integer >= 1, got 2.5 \(float\)"),
        ({"n_agents": True}, r"n_agents must be an integer >= 1, got True \(bool\)"),
        ({"n_agents": 4, "learned_agents": 2.7}, r"learned_agents must be None, an integer k"),
        ({"n_agents": 4, "learned_agents": [0, 1.5]}, r"learned_agents indices must be int"),
        ({"num_agents": 10}, r"unknown arguments 'num_agents' \(did you mean 'n_agents'\?\)"),
    ],
)
def test_mistyped_constructor_arguments(kwargs, message) -> None:
    with pytest.raises(ConfigError, match=message):
        crowd_v0.parallel_env(scene="corridor", crowd_model="sf25", **kwargs)


def test_crowdnav_misspelt_argument() -> None:
    from nsp_env.env.crowdnav import CrowdNavEnv

    with pytest.raises(ConfigError, match=r"'num_agents' \(did you mean 'n_background'\?\)"):
        CrowdNavEnv(scene="corridor", num_agents=10)


def test_action_tensor_with_grad_is_used(corridor_env) -> None:
    corridor_env.reset(seed=0)
    actions = {a: torch.zeros(2, requires_grad=True) for a in corridor_env.agents}
    obs, *_ = corridor_env.step(actions)  # was torch's RuntimeError inside np.asarray
    assert all(np.isfinite(o).all() for o in obs.values())


# -- 12: SpawnError --------------------------------------------------------------------------
def test_infeasible_spawn_refused_fast() -> None:
    # corridor's spawn region holds at most ~1,349 discs of 15 px; issue 23 asked 20000 (the
    # env's contact detector alone takes a minute to build for 20000, so the env here has 3000
    # and the sampler gets the 20000).
    env = crowd_v0.parallel_env(scene="corridor", n_agents=3000, crowd_model="sf25")
    start = time.perf_counter()
    with pytest.raises(SpawnError, match=r"at most ~1,\d{3} agents fit") as info:
        env.reset(seed=0)
    assert time.perf_counter() - start < 2.0  # was 200 rounds of redraws (155 s for 20000)
    assert isinstance(info.value, NSPEnvError) and isinstance(info.value, ValueError)
    assert isinstance(info.value, RuntimeError)  # what callers caught before
    with pytest.raises(SpawnError, match="20000 agents kept 15.0 px apart"):
        SpawnSampler(env.scene).positions(1, 20000, 15.0, torch.Generator().manual_seed(0))


def test_feasible_dense_spawn_still_placed() -> None:
    # The capacity check is necessary, not sufficient: it must not refuse what can be placed.
    sampler = SpawnSampler(load_scene("corridor"))
    position = sampler.positions(1, 300, 15.0, torch.Generator().manual_seed(0))
    gaps = torch.cdist(position[0], position[0]) + 1e9 * torch.eye(300)
    assert float(gaps.min()) >= 15.0


# -- issue 25 item 7: messages ---------------------------------------------------------------
def test_png_path_gets_a_scene_yaml_hint(tmp_path: Path) -> None:
    (tmp_path / "hall.png").write_bytes(cv2.imencode(".png", np.zeros((4, 4), np.uint8))[1])
    with pytest.raises(SceneError, match=r"is a map image; a PNG needs a scene YAML.*scenes.md"):
        load_scene(tmp_path / "hall.png")
    with pytest.raises(SceneError, match=r"file not found; and a PNG needs a scene YAML"):
        load_scene(tmp_path / "missing.png")


def fake_sdd_root(tmp_path: Path) -> Path:
    masks = tmp_path / "data" / "sdd" / "masks"
    masks.mkdir(parents=True)
    for name in ("coupa_0", "coupa_1", "gates_2"):
        (masks / f"{name}_mask.png").write_bytes(b"")
    return tmp_path / "data"


def test_sdd_video_did_you_mean(tmp_path: Path) -> None:
    root = fake_sdd_root(tmp_path)
    with pytest.raises(SceneError, match=r"not found \(did you mean 'sdd/coupa_0'\?\)"):
        load_scene("sdd/copa_0", root=root)


def test_cli_names_data_option_for_a_bad_nsp_data(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setenv("NSP_DATA", str(tmp_path / "nowhere"))
    with pytest.raises(SystemExit):
        main(["demo", "--scene", "sdd/coupa_0", "--steps", "1", "--no-video"])
    err = capsys.readouterr().err
    assert "--data" in err and "root=" not in err


def test_cli_scenes_says_no_dataset_was_found(monkeypatch, capsys) -> None:
    import nsp_env.paths
    import nsp_env.scenes.loader

    monkeypatch.setattr(nsp_env.paths, "find_data_root", lambda: None)
    monkeypatch.setattr(nsp_env.scenes.loader, "find_data_root", lambda: None)
    assert main(["scenes"]) == 0
    out = capsys.readouterr()
    assert out.out.split() == ["plaza", "corridor", "crossing"]
    assert "no dataset folder found" in out.err and "NSP_DATA" in out.err


# -- the hierarchy ---------------------------------------------------------------------------
def test_every_project_error_is_in_the_hierarchy() -> None:
    names = {cls.__name__ for cls in hierarchy()}
    defined = set()
    for path in [*(REPO / "nsp_env").rglob("*.py"), *(REPO / "policies").rglob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and re.search(r"(Error|Exception)$", node.name):
                defined.add(node.name)
    assert defined - names == set(), "error classes outside the NSPEnvError hierarchy"
    assert all(issubclass(cls, ValueError) for cls in hierarchy())


def test_docs_errors_lists_the_hierarchy() -> None:
    page = (REPO / "docs" / "errors.md").read_text()
    assert hierarchy_table() in page, "regenerate it: python -m nsp_env.errors"


def test_excerpt_is_bounded_and_cheap() -> None:
    huge = [list(range(10**6))] * 1000  # 10^9 items by reference
    start = time.perf_counter()
    text = excerpt(huge)
    assert len(text) <= 80 and time.perf_counter() - start < 0.1
    assert "..." in excerpt("x" * 10**7) and len(excerpt("x" * 10**7)) <= 80
    assert nsp_env.errors.NSPEnvError is NSPEnvError


def test_lstm_predictor_shapes_checked_before_building(tmp_path: Path) -> None:
    from nsp_env.models.deep_predictor import load_lstm_predictor
    from nsp_env.models.registry import resolve_checkpoint

    source = resolve_checkpoint("lstm_predictor")
    bad = with_config(source, tmp_path / "wide.safetensors", hidden_dim=4096)
    with pytest.raises(CheckpointError, match="tensors of the wrong shape"):
        load_lstm_predictor(bad)


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("metres_per_pixel: 1.0e-300", "below 0.001 m/px.*not pixels per metre"),
        ("metres_per_pixel: 25.0", "above 10 m/px"),
        ("metres_per_pixel: 0.04\nagent_radius_px: 1.0e+300", "above 40 px, the map's size"),
        ("metres_per_pixel: 0.04\nboundary_width_px: 1.0e+12", "above 40 px, the map's size"),
    ],
)
def test_scene_number_magnitudes_bounded(tmp_path: Path, line: str, message: str) -> None:
    # Finite but absurd scales made radii of 10^299 px (and inf forces) before.
    text = f"map: map.png\n{line}\nlabels: {{0: free}}\n"
    with pytest.raises(SceneError, match=message):
        load_scene(write_scene(tmp_path, text, np.zeros((30, 40), np.uint8)))
