"""Every kind of bad input gets a project error whose message names the problem and the fix.

Never a NaN, a silent clamp or a traceback from deep inside torch / numpy / cv2 / yaml. One test
(or one parametrised case) per kind; docs/errors.md lists the same cases as a table. Everything
here is built in ``tmp_path``: no real data is read.
"""

from __future__ import annotations

import json
import os
import pickle
import re
from pathlib import Path

import cv2
import gymnasium
import numpy as np
import pytest
import torch
import yaml
from safetensors.torch import load_file, save_file

import nsp_env  # noqa: F401 - registers nsp_env/CrowdNav-v0
from nsp_env import crowd_v0
from nsp_env.cli import main
from nsp_env.datasets import DatasetError, DatasetMissingError
from nsp_env.datasets.nsp_pickle import load_nsp_split, read_nsp_pickle
from nsp_env.datasets.sdd_raw import read_raw_file
from nsp_env.datasets.sgan import read_sgan_file
from nsp_env.datasets.trajnet import read_trajnet_file, trajnet_videos
from nsp_env.env import ActionError, CrowdConfig
from nsp_env.models.checkpoint import CheckpointError, load_nsp, read_header, save_nsp
from nsp_env.models.config import NSPConfig
from nsp_env.models.networks import NSPModel
from nsp_env.models.registry import resolve_checkpoint
from nsp_env.scenes import SceneError, load_scene
from policies import NSPPolicy

CROWDNAV_ID = "nsp_env/CrowdNav-v0"
IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


def make_unreadable(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``chmod 000`` the file; as root (which reads it anyway) make every open of it fail."""
    path.chmod(0)
    if not os.access(path, os.R_OK):
        return
    target = os.path.realpath(path)
    real_open = open
    real_fromfile = np.fromfile

    def denied(file):
        if isinstance(file, (str, os.PathLike)) and os.path.realpath(file) == target:
            raise PermissionError(13, "Permission denied", os.fspath(file))

    def fake_open(file, *args, **kwargs):
        denied(file)
        return real_open(file, *args, **kwargs)

    def fake_fromfile(file, *args, **kwargs):
        denied(file)
        return real_fromfile(file, *args, **kwargs)

    monkeypatch.setattr("builtins.open", fake_open)
    monkeypatch.setattr(np, "fromfile", fake_fromfile)
    real_read_text = Path.read_text

    def fake_read_text(self, *args, **kwargs):
        denied(self)
        return real_read_text(self, *args, **kwargs)

    monkeypatch.setattr(Path, "read_text", fake_read_text)


# -- actions ---------------------------------------------------------------------------------
#: (bad action, what the message must say)
BAD_ACTIONS = {
    "nan": (np.array([np.nan, 0.0]), "NaN or infinite.*must be finite"),
    "+inf": (np.array([0.0, np.inf]), "NaN or infinite.*must be finite"),
    "-inf": (np.array([-np.inf, 0.0]), "NaN or infinite.*must be finite"),
    "shape (3,)": (np.zeros(3), r"shape \(3,\); expected shape \(2,\)"),
    "shape (1, 2)": (np.zeros((1, 2)), r"shape \(1, 2\); expected shape \(2,\)"),
    "scalar": (1.0, r"shape \(\); expected shape \(2,\)"),
    "word": ("fast", "not numeric"),
    "numeric strings": (np.array(["1.0", "2.0"]), "not numeric: string dtype"),
    "object array": (np.array([1.0, None], dtype=object), "not numeric: object dtype"),
    "complex": (np.array([1.0 + 1.0j, 0.0]), "not numeric: complex dtype"),
    "boolean": (np.array([True, False]), "not numeric: boolean dtype"),
    "ragged": ([[1.0], [2.0, 3.0]], "not numeric"),
    "None (no action)": (None, "is None"),
}


@pytest.fixture(scope="module")
def parallel_env():
    return crowd_v0.parallel_env(scene="corridor", n_agents=6, learned_agents=3)


@pytest.fixture(scope="module")
def crowdnav():
    return gymnasium.make(CROWDNAV_ID, scene="corridor", n_background=5, max_steps=20)


@pytest.mark.parametrize("name", BAD_ACTIONS)
def test_parallel_env_refuses_bad_action(parallel_env, name: str) -> None:
    bad, message = BAD_ACTIONS[name]
    parallel_env.reset(seed=0)
    actions = {a: np.zeros(2) for a in parallel_env.agents}
    actions["ped_1"] = bad
    with pytest.raises(ActionError, match=message) as info:
        parallel_env.step(actions)
    assert "ped_1" in str(info.value)  # names the agent


@pytest.mark.parametrize("name", BAD_ACTIONS)
def test_crowdnav_refuses_bad_action(crowdnav, name: str) -> None:
    bad, message = BAD_ACTIONS[name]
    crowdnav.reset(seed=0)
    with pytest.raises(ActionError, match=message):
        crowdnav.step(bad)


def test_parallel_env_unknown_agent(parallel_env) -> None:
    parallel_env.reset(seed=0)
    actions = {a: np.zeros(2) for a in parallel_env.agents}
    with pytest.raises(ActionError, match=r"unknown agents \['ped_7'\]; known agents"):
        parallel_env.step({**actions, "ped_7": np.zeros(2)})
    with pytest.raises(ActionError, match="unknown agent 'robot'"):
        parallel_env.action_space("robot")


def test_parallel_env_missing_agent_is_refused(parallel_env) -> None:
    """A live agent without an action is refused (it does not coast), as CrowdNav's None."""
    parallel_env.reset(seed=0)
    actions = {a: np.zeros(2) for a in parallel_env.agents}
    del actions["ped_2"]
    with pytest.raises(ActionError, match=r"no action for live agents \['ped_2'\].*env.agents"):
        parallel_env.step(actions)


def test_parallel_env_action_for_terminated_agent(parallel_env) -> None:
    pos = np.array([[200.0, 150], [400, 150], [600, 150], [800, 150], [1000, 150], [1200, 150]])
    goals = np.array([[205.0, 150], [1400, 150], [100, 150], [1400, 100], [100, 100], [1400, 200]])
    parallel_env.reset(seed=0, options={"positions_px": pos, "goals_px": goals})
    _, _, terminations, _, _ = parallel_env.step({a: np.zeros(2) for a in parallel_env.agents})
    assert terminations["ped_0"] and "ped_0" not in parallel_env.agents
    actions = {a: np.zeros(2) for a in ["ped_0", *parallel_env.agents]}
    with pytest.raises(ActionError, match=r"already terminated.*\['ped_0'\]; act only for"):
        parallel_env.step(actions)


def test_crowdnav_step_after_episode_end(crowdnav) -> None:
    crowdnav.reset(seed=0)
    crowdnav.unwrapped._done = True  # as after termination or truncation
    with pytest.raises(RuntimeError, match="episode is over.*call reset"):
        crowdnav.step(np.zeros(2))


@pytest.mark.parametrize("which", ["parallel", "crowdnav"])
def test_out_of_bounds_action_is_clipped_and_reported(parallel_env, crowdnav, which) -> None:
    if which == "parallel":
        parallel_env.reset(seed=0)
        actions = {a: np.zeros(2) for a in parallel_env.agents}
        actions["ped_0"] = np.array([100.0, 0.0])
        *_, infos = parallel_env.step(actions)
        assert infos["ped_0"]["action_clipped"] and not infos["ped_1"]["action_clipped"]
    else:
        crowdnav.reset(seed=0)
        *_, info = crowdnav.step(np.array([0.0, -100.0]))
        assert info["action_clipped"]
        assert np.abs(info["acceleration"]).max() <= 5.0 + 1e-4


@pytest.mark.parametrize("which", ["parallel", "crowdnav"])
def test_out_of_bounds_action_refused_with_error_policy(which) -> None:
    config = CrowdConfig(n_agents=6, action_out_of_bounds="error")
    message = r"outside \[-5.0, 5.0\] m/s\^2.*action_out_of_bounds='clip'"
    if which == "parallel":
        env = crowd_v0.parallel_env(scene="corridor", learned_agents=3, config=config)
        env.reset(seed=0)
        actions = {a: np.zeros(2) for a in env.agents}
        actions["ped_0"] = np.array([6.0, 0.0])
        with pytest.raises(ActionError, match=message):
            env.step(actions)
    else:
        env = gymnasium.make(CROWDNAV_ID, scene="corridor", n_background=5, config=config)
        env.reset(seed=0)
        with pytest.raises(ActionError, match=message):
            env.step(np.array([0.0, -6.0]))


ENV_ARGUMENTS = {
    "parallel n_agents=0": ("parallel", {"n_agents": 0}, "n_agents must be at least 1, got 0"),
    "parallel n_agents<0": ("parallel", {"n_agents": -2}, "n_agents must be at least 1, got -2"),
    "parallel learned > n": (
        "parallel",
        {"n_agents": 6, "learned_agents": 7},
        "learned_agents=7 must be between 0 and n_agents=6",
    ),
    "parallel learned index": (
        "parallel",
        {"n_agents": 6, "learned_agents": [0, 9]},
        r"learned_agents indices must lie in \[0, 6\), got \[0, 9\]",
    ),
    "parallel render_mode": (
        "parallel",
        {"n_agents": 6, "render_mode": "window"},
        "render_mode must be one of",
    ),
    "crowdnav n_background<0": (
        "crowdnav",
        {"n_background": -1},
        "n_background must be >= 0, got -1",
    ),
    "crowdnav radius_m<0": (
        "crowdnav",
        {"n_background": 3, "radius_m": -1},
        "radius_m must be a positive number",
    ),
    "crowdnav max_steps=0": (
        "crowdnav",
        {"n_background": 3, "max_steps": 0},
        "max_steps must be at least 1, got 0",
    ),
}


@pytest.mark.parametrize("case", ENV_ARGUMENTS)
def test_env_bad_constructor_argument(case: str) -> None:
    which, kwargs, message = ENV_ARGUMENTS[case]
    with pytest.raises(ValueError, match=message):
        if which == "parallel":
            crowd_v0.parallel_env(scene="corridor", **kwargs)
        else:
            gymnasium.make(CROWDNAV_ID, scene="corridor", **kwargs)


# -- scenes ----------------------------------------------------------------------------------
def write_scene(folder: Path, **changes) -> Path:
    """A valid 40 x 30 px custom scene (floor 0, a wall block 1) with ``changes`` to its YAML;
    a change to None removes the key."""
    labels = np.zeros((30, 40), np.uint8)
    labels[10:20, 15:25] = 1
    cv2.imwrite(str(folder / "hall.png"), labels)
    data = {
        "map": "hall.png",
        "metres_per_pixel": 0.04,
        "labels": {0: {"name": "floor", "terrain": "free"}, 1: "obstacle"},
    }
    data.update(changes)
    data = {k: v for k, v in data.items() if v is not None}
    path = folder / "hall.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_valid_scene_loads(tmp_path: Path) -> None:
    assert load_scene(write_scene(tmp_path)).labels.shape == (30, 40)


def test_scene_missing_yaml(tmp_path: Path) -> None:
    with pytest.raises(SceneError, match=r"nope\.yaml: not found; check the path"):
        load_scene(tmp_path / "nope.yaml")


def test_scene_yaml_is_a_folder(tmp_path: Path) -> None:
    (tmp_path / "dir.yaml").mkdir()
    with pytest.raises(SceneError, match=r"dir\.yaml: is a folder, not a scene file"):
        load_scene(tmp_path / "dir.yaml")


def test_scene_yaml_unreadable(tmp_path: Path, monkeypatch) -> None:
    path = write_scene(tmp_path)
    make_unreadable(path, monkeypatch)
    with pytest.raises(SceneError, match=r"hall\.yaml: cannot be read .*permissions"):
        load_scene(path)


def test_scene_yaml_not_text(tmp_path: Path) -> None:
    path = tmp_path / "binary.yaml"
    path.write_bytes(bytes(range(256)))
    with pytest.raises(SceneError, match="is not a UTF-8 text"):
        load_scene(path)


def test_scene_yaml_syntax_error(tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("map: [unclosed\nmetres_per_pixel: 0.04\n")
    with pytest.raises(SceneError, match="(?s)is not valid YAML.*fix the syntax"):
        load_scene(path)


def test_scene_yaml_not_a_mapping(tmp_path: Path) -> None:
    path = tmp_path / "list.yaml"
    path.write_text("- map.png\n- 0.04\n")
    with pytest.raises(SceneError, match="must hold a mapping with keys map, metres_per_pixel"):
        load_scene(path)


@pytest.mark.parametrize("kind", ["missing", "folder", "unreadable", "not an image", "empty"])
def test_scene_map_file_problems(tmp_path: Path, monkeypatch, kind: str) -> None:
    path = write_scene(tmp_path)
    png = tmp_path / "hall.png"
    message = {
        "missing": r"map image .*hall\.png not found; fix the path",
        "folder": r"map image .*hall\.png is a folder",
        "unreadable": r"map image .*hall\.png cannot be read .*permissions",
        "not an image": r"map image .*hall\.png is not a readable image; save it as a PNG",
        "empty": r"map image .*hall\.png is not a readable image",
    }[kind]
    if kind == "missing":
        png.unlink()
    elif kind == "folder":
        png.unlink()
        png.mkdir()
    elif kind == "unreadable":
        make_unreadable(png, monkeypatch)
    elif kind == "not an image":
        png.write_text("this is not a PNG\n")
    else:
        png.write_bytes(b"")
    with pytest.raises(SceneError, match=message):
        load_scene(path)


def test_scene_label_value_not_declared(tmp_path: Path) -> None:
    path = write_scene(tmp_path)
    labels = cv2.imread(str(tmp_path / "hall.png"), cv2.IMREAD_UNCHANGED)
    labels[0, 0] = 7
    cv2.imwrite(str(tmp_path / "hall.png"), labels)
    with pytest.raises(SceneError, match=r"pixel values \[7\] that labels does not declare"):
        load_scene(path)


def test_scene_no_walkable_cell(tmp_path: Path) -> None:
    path = write_scene(tmp_path, labels={0: "obstacle", 1: "obstacle"})
    with pytest.raises(SceneError, match="no walkable cell; declare a free or weak label"):
        load_scene(path)


@pytest.mark.parametrize("key", ["spawn", "goals"])
def test_scene_region_inside_obstacles(tmp_path: Path, key: str) -> None:
    path = write_scene(tmp_path, **{key: [[16, 11, 24, 19]]})  # inside the wall block
    with pytest.raises(SceneError, match=f"{key}: rectangle .* lies entirely on obstacles"):
        load_scene(path)


def test_scene_region_outside_map(tmp_path: Path) -> None:
    path = write_scene(tmp_path, goals=[[100, 100, 120, 120]])
    with pytest.raises(SceneError, match=r"goals: rectangle .* lies outside the 40x30 px map"):
        load_scene(path)


def test_scene_boundary_band_blocked(tmp_path: Path) -> None:
    labels = np.ones((30, 40), np.uint8)
    labels[12:18, 15:25] = 0  # floor only in the middle
    path = write_scene(tmp_path, boundary_width_px=2)
    cv2.imwrite(str(tmp_path / "hall.png"), labels)
    with pytest.raises(SceneError, match="spawn: 'boundary' has no walkable cell"):
        load_scene(path)


def test_scene_missing_keys(tmp_path: Path) -> None:
    path = write_scene(tmp_path, metres_per_pixel=None)
    with pytest.raises(SceneError, match=r"missing required keys \['metres_per_pixel'\]"):
        load_scene(path)


def test_scene_unknown_key_with_hint(tmp_path: Path) -> None:
    path = write_scene(tmp_path, metres_per_pixle=0.04)
    message = r"unknown keys 'metres_per_pixle' \(did you mean 'metres_per_pixel'\?\)"
    with pytest.raises(SceneError, match=message):
        load_scene(path)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("metres_per_pixel", "abc"),
        ("metres_per_pixel", "0.04"),
        ("metres_per_pixel", True),
        ("metres_per_pixel", -0.04),
        ("metres_per_pixel", 0),
        ("agent_radius_px", "big"),
        ("boundary_width_px", [60]),
    ],
)
def test_scene_mistyped_or_non_positive_number(tmp_path: Path, key: str, value) -> None:
    path = write_scene(tmp_path, **{key: value})
    with pytest.raises(SceneError, match=f"{key} must be a positive number, got"):
        load_scene(path)


def test_scene_unknown_terrain(tmp_path: Path) -> None:
    path = write_scene(tmp_path, labels={0: "free", 1: "lava"})
    with pytest.raises(SceneError, match="unknown terrain 'lava' for value 1; use one of free"):
        load_scene(path)


def test_scene_mistyped_map_key(tmp_path: Path) -> None:
    path = write_scene(tmp_path, map=3)
    with pytest.raises(SceneError, match="map must be the path to a label PNG, got 3"):
        load_scene(path)


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("plazza", r"unknown scene 'plazza' \(did you mean 'plaza'\?\); give a built-in name"),
        ("zara2", r"did you mean 'eth_ucy/zara2'\?"),
        ("coupa_0", r"did you mean 'sdd/coupa_0'\?"),
    ],
)
def test_unknown_builtin_scene(name: str, message: str) -> None:
    with pytest.raises(SceneError, match=message):
        load_scene(name)


# -- checkpoints -----------------------------------------------------------------------------
TINY = NSPConfig(embed_dim=4, hidden_dim=4, code_dim=2, decoder_dims=(4,))


@pytest.fixture
def tiny_checkpoint(tmp_path: Path) -> Path:
    torch.manual_seed(0)
    return save_nsp(tmp_path / "tiny.safetensors", NSPModel(TINY), card={"note": "test"})


def rewrite(path: Path, out: Path, drop: str | None = None, **metadata: str) -> Path:
    """Copy a checkpoint with changed header entries and/or without tensors starting ``drop``."""
    tensors = load_file(str(path))
    if drop:
        tensors = {k: v for k, v in tensors.items() if not k.startswith(drop)}
    save_file(tensors, str(out), metadata={**read_header(path), **metadata})
    return out


def test_tiny_checkpoint_loads(tiny_checkpoint: Path) -> None:
    model, cvae, card = load_nsp(tiny_checkpoint)
    assert cvae is None and card == {"note": "test"} and model.config == TINY


@pytest.mark.parametrize(
    ("kind", "message"),
    [
        ("truncated in the tensors", "is corrupt or truncated"),
        ("truncated in the header", r"is not a safetensors checkpoint \(truncated or corrupt"),
        ("random bytes", r"is not a safetensors checkpoint \(truncated or corrupt"),
        ("empty file", r"is not a safetensors checkpoint \(truncated or corrupt"),
        ("json header is a list", "the header is not a JSON object"),
    ],
)
def test_checkpoint_corrupt(tiny_checkpoint: Path, tmp_path: Path, kind: str, message) -> None:
    data = tiny_checkpoint.read_bytes()
    bad = tmp_path / "bad.safetensors"
    if kind == "truncated in the tensors":
        bad.write_bytes(data[: len(data) - 100])
    elif kind == "truncated in the header":
        bad.write_bytes(data[:40])
    elif kind == "random bytes":
        bad.write_bytes(np.random.default_rng(0).bytes(4096))
    elif kind == "empty file":
        bad.write_bytes(b"")
    else:
        bad.write_bytes(len(b"[1, 2]").to_bytes(8, "little") + b"[1, 2]")
    with pytest.raises(CheckpointError, match=message):
        load_nsp(bad)


@pytest.mark.parametrize("version", ["2", "0", "abc"])
def test_checkpoint_wrong_schema_version(tiny_checkpoint: Path, tmp_path: Path, version) -> None:
    bad = rewrite(tiny_checkpoint, tmp_path / "v.safetensors", schema_version=version)
    message = f"schema version {version}; this nsp-env reads version 1.*Upgrade nsp-env"
    with pytest.raises(CheckpointError, match=message):
        load_nsp(bad)


def test_checkpoint_config_does_not_match_tensors(tiny_checkpoint: Path, tmp_path: Path) -> None:
    config = TINY.to_dict() | {"hidden_dim": 8}
    bad = rewrite(tiny_checkpoint, tmp_path / "arch.safetensors", config=json.dumps(config))
    with pytest.raises(
        CheckpointError,
        match=r"architecture in its own config: \d+ tensors of the wrong shape, e\.g\.",
    ):
        load_nsp(bad)


def test_checkpoint_missing_tensors(tiny_checkpoint: Path, tmp_path: Path) -> None:
    bad = rewrite(tiny_checkpoint, tmp_path / "part.safetensors", drop="nsp.goal")
    with pytest.raises(CheckpointError, match=r"18 tensors missing \(nsp\.goal\..* and 15 more"):
        load_nsp(bad)


def test_checkpoint_missing_cvae_tensors(tiny_checkpoint: Path, tmp_path: Path) -> None:
    bad = rewrite(tiny_checkpoint, tmp_path / "cvae.safetensors", has_cvae="True")
    with pytest.raises(CheckpointError, match=r"architecture .*: \d+ tensors missing \(cvae\."):
        load_nsp(bad)


@pytest.mark.parametrize(
    ("config", "message"),
    [
        ("{not json", "model config is unreadable or incompatible"),
        ('{"hidden_dim": 4, "wings": 2}', r"unknown NSPConfig fields \['wings'\]"),
        ('{"hidden_dim": "four"}', r"hidden_dim = 'four' \(str\); expected an integer in"),
    ],
)
def test_checkpoint_bad_config(tiny_checkpoint: Path, tmp_path: Path, config, message) -> None:
    bad = rewrite(tiny_checkpoint, tmp_path / "cfg.safetensors", config=config)
    with pytest.raises(CheckpointError, match=message):
        load_nsp(bad)


def test_checkpoint_without_config(tiny_checkpoint: Path, tmp_path: Path) -> None:
    tensors = load_file(str(tiny_checkpoint))
    meta = {k: v for k, v in read_header(tiny_checkpoint).items() if k != "config"}
    save_file(tensors, str(tmp_path / "nocfg.safetensors"), metadata=meta)
    with pytest.raises(CheckpointError, match="no 'config' entry"):
        load_nsp(tmp_path / "nocfg.safetensors")


def test_checkpoint_foreign_safetensors(tmp_path: Path) -> None:
    save_file({"w": torch.zeros(2)}, str(tmp_path / "other.safetensors"))
    with pytest.raises(CheckpointError, match="not an nsp-env NSP checkpoint.*'nsp-env/nsp'"):
        load_nsp(tmp_path / "other.safetensors")


class _RunsCode:
    """Unpickling this would create ``marker``: a stand-in for a malicious checkpoint."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


@pytest.mark.parametrize("writer", ["torch.save", "torch.save legacy", "pickle.dump"])
def test_checkpoint_pickle_is_refused_unopened(tmp_path: Path, writer: str) -> None:
    marker = tmp_path / "code_ran"
    path = tmp_path / "evil.pt"
    payload = {"state_dict": _RunsCode(marker)}
    if writer == "torch.save":
        torch.save(payload, path)
    elif writer == "torch.save legacy":
        torch.save(payload, path, _use_new_zipfile_serialization=False)
    else:
        path.write_bytes(pickle.dumps(payload, protocol=4))
    probe = tmp_path / "probe"
    pickle.loads(pickle.dumps(_RunsCode(probe)))  # the payload is live: unpickling runs it
    assert probe.exists() and not marker.exists()
    with pytest.raises(CheckpointError, match="torch/pickle file.*never unpickles"):
        load_nsp(resolve_checkpoint(path))
    with pytest.raises(CheckpointError, match="torch/pickle file"):
        NSPPolicy.from_checkpoint(path)
    assert not marker.exists()


def test_checkpoint_nonexistent_path(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=r"nope\.safetensors does not exist"):
        load_nsp(tmp_path / "nope.safetensors")
    with pytest.raises(CheckpointError, match=r"nope\.safetensors does not exist"):
        resolve_checkpoint(tmp_path / "nope.safetensors")


def test_checkpoint_path_is_a_folder(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="is a folder; give the path to a .safetensors"):
        load_nsp(tmp_path)
    with pytest.raises(CheckpointError, match="does not exist"):
        resolve_checkpoint(tmp_path)  # a folder is not a checkpoint file


def test_checkpoint_unreadable(tiny_checkpoint: Path, monkeypatch) -> None:
    make_unreadable(tiny_checkpoint, monkeypatch)
    with pytest.raises(CheckpointError, match="cannot be read .*permissions"):
        load_nsp(tiny_checkpoint)


def test_unknown_checkpoint_name() -> None:
    with pytest.raises(CheckpointError, match=r"no shipped checkpoint named 'sdd2' \(shipped: "):
        resolve_checkpoint("sdd2")


@pytest.mark.parametrize("spec", ["no_such_model", "missing/model.safetensors"])
def test_nsp_policy_from_bad_checkpoint(spec: str) -> None:
    with pytest.raises(CheckpointError, match=re.escape(spec)):
        NSPPolicy.from_checkpoint(spec)


# -- data files ------------------------------------------------------------------------------
GOOD_TRAJNET = "0 1 1.0 2.0\n12 1 1.1 2.0\n0 2 3.0 4.0\n12 2 3.0 4.1\n"
GOOD_SGAN = "0\t1\t1.0\t2.0\n0\t2\t3.0\t4.0\n10\t1\t1.1\t2.0\n10\t2\t3.0\t4.1\n"
_RAW = '{t} 10 10 20 20 {f} 0 0 0 "Pedestrian"\n'
GOOD_RAW = "".join(_RAW.format(t=t, f=f) for t in (0, 1) for f in (0, 12, 24))


def read_trajnet(path: Path):
    return read_trajnet_file(path, ratio=0.05)


READERS = {
    "trajnet": (read_trajnet, "coupa_0.txt", GOOD_TRAJNET),
    "sgan": (read_sgan_file, "biwi_eth_train.txt", GOOD_SGAN),
    "sdd raw": (read_raw_file, "coupa_0.txt", GOOD_RAW),
}


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("reader", READERS)
def test_data_file_good_reads(tmp_path: Path, reader: str) -> None:
    read, name, good = READERS[reader]
    assert len(read(write(tmp_path, name, good))) == len(good.splitlines())


@pytest.mark.parametrize("reader", READERS)
@pytest.mark.parametrize("kind", ["not a number", "column count", "non-finite"])
def test_data_file_malformed_line(tmp_path: Path, reader: str, kind: str) -> None:
    read, name, good = READERS[reader]
    lines = good.splitlines()
    cells = lines[2].split()
    if kind == "not a number":
        cells[2] = "1.O"
    elif kind == "column count":
        cells = cells[:-1]
    else:
        cells[2] = "nan"
    lines[2] = "\t".join(cells)
    path = write(tmp_path, name, "\n".join(lines) + "\n")
    message = {
        "not a number": r"line 3: malformed .*'1\.O' is not a number",
        "column count": r"line 3: malformed .*expected \d+ columns, found \d+",
        "non-finite": "line 3: non-finite value",
    }[kind]
    with pytest.raises(DatasetError, match=re.escape(str(path)) + ", " + message) as info:
        read(path)
    assert info.value.line == 3 and info.value.path == str(path)
    assert "(fix: " in str(info.value)


@pytest.mark.parametrize("reader", READERS)
@pytest.mark.parametrize("text", ["", "\n  \n"])
def test_data_file_empty(tmp_path: Path, reader: str, text: str) -> None:
    read, name, _ = READERS[reader]
    with pytest.raises(DatasetError, match="line 1: .* is empty"):
        read(write(tmp_path, name, text))


@pytest.mark.parametrize("reader", READERS)
def test_data_file_frames_out_of_order_are_refused(tmp_path: Path, reader: str) -> None:
    """Deliberate: loaders refuse out-of-order frames (never sort silently), naming the line."""
    read, name, good = READERS[reader]
    lines = good.splitlines()
    if reader == "sgan":  # sorted by frame over the whole file
        lines[1], lines[2] = lines[2], lines[1]
        bad_line = 3
    else:  # each track's rows in time order
        lines[0], lines[1] = lines[1], lines[0]
        bad_line = 2
    with pytest.raises(DatasetError, match=f"line {bad_line}: frames out of order"):
        read(write(tmp_path, name, "\n".join(lines) + "\n"))


@pytest.mark.parametrize("reader", READERS)
def test_data_file_duplicate_rows(tmp_path: Path, reader: str) -> None:
    read, name, good = READERS[reader]
    lines = good.splitlines()
    lines.insert(2, lines[1])
    with pytest.raises(DatasetError, match="line 3: duplicate row .* already appears on line 2"):
        read(write(tmp_path, name, "\n".join(lines) + "\n"))


@pytest.mark.parametrize("reader", READERS)
def test_data_file_missing(tmp_path: Path, reader: str) -> None:
    read, name, _ = READERS[reader]
    with pytest.raises(DatasetMissingError, match="not found.*fix: check the data root"):
        read(tmp_path / name)


def test_data_file_unreadable(tmp_path: Path, monkeypatch) -> None:
    path = write(tmp_path, "coupa_0.txt", GOOD_TRAJNET)
    make_unreadable(path, monkeypatch)
    with pytest.raises(DatasetError, match="cannot be read .*fix: check the file's permissions"):
        read_trajnet(path)


def test_data_trajnet_off_grid_frame(tmp_path: Path) -> None:
    path = write(tmp_path, "coupa_0.txt", GOOD_TRAJNET.replace("12 1", "13 1"))
    with pytest.raises(DatasetError, match="line 2: frame 13 is not a multiple of 12"):
        read_trajnet(path)


def test_data_sdd_raw_unknown_label(tmp_path: Path) -> None:
    path = write(tmp_path, "coupa_0.txt", GOOD_RAW.replace('"Pedestrian"', '"Unicorn"', 1))
    with pytest.raises(DatasetError, match=r"line 1: malformed .*'\"Unicorn\"' is not a number"):
        read_raw_file(path)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"\x00garbage", "cannot unpickle"),
        (pickle.dumps({"not": "a list"}), r"expected a list \[positions, indices, names\]"),
        (pickle.dumps([[np.zeros((1, 20, 2))], [], ["v"]]), "the three lists differ in length"),
        (pickle.dumps([[np.zeros((1, 8, 2))], [[0]], ["v"]]), r"expected \[n, 20, 2\]"),
    ],
)
def test_data_nsp_pickle_malformed(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "test.pickle"
    path.write_bytes(content)
    with pytest.raises(DatasetError, match=message):
        read_nsp_pickle(path)


def test_data_wrong_root(tmp_path: Path) -> None:
    with pytest.raises(DatasetMissingError, match="data root .*nope does not exist.*NSP_DATA"):
        trajnet_videos(tmp_path / "nope")
    with pytest.raises(DatasetMissingError, match="data root .*nope does not exist"):
        load_nsp_split(tmp_path / "nope", "test")


def test_nsp_data_naming_no_folder_is_an_error_not_a_fallback(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from nsp_env.paths import DataNotFoundError, data_root, find_data_root

    monkeypatch.setenv("NSP_DATA", str(tmp_path / "typo"))
    assert find_data_root() is None  # ../shared/data is not used behind the user's back
    with pytest.raises(DataNotFoundError, match=r"NSP_DATA=.*typo is not a folder.*unset it"):
        data_root()
    monkeypatch.setenv("NSP_DATA", str(tmp_path))
    assert data_root() == tmp_path.resolve()


def test_data_root_without_dataset(tmp_path: Path) -> None:
    with pytest.raises(DatasetMissingError, match="TrajNet test folder not found"):
        trajnet_videos(tmp_path, "test")
    with pytest.raises(DatasetMissingError, match=r"test\.pickle: NSP pickle not found"):
        load_nsp_split(tmp_path, "test")


# -- CLI -------------------------------------------------------------------------------------
CLI_CASES = {
    "negative agents": (["demo", "--agents", "-3"], "argument --agents: expected a positive"),
    "zero agents": (["demo", "--agents", "0"], "expected a positive integer, got 0"),
    "agents not a number": (["demo", "--agents", "many"], "expected a positive integer, got"),
    "zero steps": (["demo", "--steps", "0"], "argument --steps: expected a positive integer"),
    "density agent count": (["density", "--agents", "50", "-1"], "expected a positive integer"),
    "density zero seeds": (["density", "--seeds", "0"], "argument --seeds: expected a positive"),
    "bad threads": (["--threads", "0", "scenes"], "argument --threads: expected a positive"),
    "seed not a number": (["demo", "--seed", "x1"], r"argument --seed: expected a seed"),
    "negative seed": (["demo", "--seed", "-1"], r"expected a seed 0 <= seed < 2\*\*63"),
    "huge seed": (["train", "--seed", str(2**64)], r"expected a seed 0 <= seed < 2\*\*63"),
    "unknown scene": (
        ["demo", "--scene", "no-such-scene", "--steps", "1", "--no-video"],
        "unknown scene 'no-such-scene'",
    ),
    "missing scene file": (
        ["demo", "--scene", "missing/hall.yaml", "--steps", "1", "--no-video"],
        r"hall\.yaml: not found",
    ),
    "unknown model": (
        ["demo", "--model", "bogus", "--steps", "1", "--no-video"],
        "unknown crowd model 'bogus'",
    ),
    "model checkpoint missing": (
        ["demo", "--model", "nsp:missing/x.safetensors", "--steps", "1", "--no-video"],
        r"x\.safetensors does not exist",
    ),
    "evaluate checkpoint missing": (
        ["evaluate", "--checkpoint", "missing/x.safetensors"],
        r"x\.safetensors does not exist",
    ),
    "evaluate checkpoint name": (
        ["evaluate", "--checkpoint", "no_such_model"],
        "no shipped checkpoint named 'no_such_model'",
    ),
    "evaluate data missing": (
        ["evaluate", "--data", "missing/data"],
        "argument --data: missing/data is not a folder",
    ),
    "train data missing": (["train", "--data", "missing/data"], "argument --data: .*not a folder"),
    "unknown choice": (["evaluate", "--goals", "oracle"], "argument --goals: invalid choice"),
    "unknown command": (["fly"], "invalid choice: 'fly'"),
}


@pytest.mark.parametrize("case", CLI_CASES)
def test_cli_bad_option_value(case: str, capsys, tmp_path: Path, monkeypatch) -> None:
    argv, message = CLI_CASES[case]
    monkeypatch.chdir(tmp_path)  # relative "missing/..." paths; nothing written in the repo
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: nsp-env"), err
    assert re.search(r"nsp-env( \w+)?: error: .*" + message, err), err
    assert "Traceback" not in err
    assert not (tmp_path / "nsp_env_demo").exists()


def test_unknown_network_precision_is_refused() -> None:
    with pytest.raises(ValueError, match="network_precision must be 'float32' or 'bfloat16'"):
        CrowdConfig(network_precision="float16")
