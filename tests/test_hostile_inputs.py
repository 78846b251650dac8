"""Property tests: hostile scene YAMLs, label maps, reset options and checkpoint headers.

Whatever hypothesis generates, the loaders either succeed or raise a project error
(`NSPEnvError`), within a time bound (hypothesis' deadline) and a memory bound (tracemalloc's
peak of Python and numpy allocations). Small ``max_examples`` so that they run in CI.
"""

from __future__ import annotations

import functools
import json
import struct
import tracemalloc
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from safetensors.torch import save_file

from nsp_env import crowd_v0
from nsp_env.errors import NSPEnvError
from nsp_env.models.checkpoint import load_nsp, save_nsp
from nsp_env.models.config import NSPConfig
from nsp_env.models.networks import NSPModel
from nsp_env.scenes import Scene, load_scene

#: Peak Python/numpy memory a refused input may cost, bytes.
MEMORY_BOUND = 64 << 20
SETTINGS = settings(
    max_examples=30,
    deadline=3000,  # ms per example; the old alias bomb took > 60 s
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
TINY = NSPConfig(embed_dim=4, hidden_dim=4, code_dim=2, decoder_dims=(4,))


def refused_or_done(call) -> object:
    """Run ``call``; return its value or the project error; fail on anything else or on a peak
    above `MEMORY_BOUND`."""
    tracemalloc.start()
    try:
        try:
            result = call()
        except NSPEnvError as err:
            result = err
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < MEMORY_BOUND, f"peak {peak / 2**20:.0f} MiB"
    if isinstance(result, NSPEnvError):
        assert len(str(result)) < 2000, "messages quote bounded excerpts"
    return result


# -- scene YAMLs -----------------------------------------------------------------------------
def alias_bomb(width: int, levels: int) -> str:
    items = ", ".join(["lol"] * width)
    parts = [f"&a0 [{items}]"]
    for level in range(1, levels):
        parts.append(f"&a{level} [{', '.join([f'*a{level - 1}'] * width)}]")
    return f"[{', '.join(parts)}]"


yaml_scalars = st.one_of(
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=30),
    st.booleans(),
    st.none(),
).map(json.dumps)
yaml_values = st.recursive(
    yaml_scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=5).map(lambda xs: "[" + ", ".join(xs) + "]"),
        st.dictionaries(st.sampled_from(["a", "0", "1", "terrain", "name"]), inner, max_size=4).map(
            lambda d: "{" + ", ".join(f"{k}: {v}" for k, v in d.items()) + "}"
        ),
    ),
    max_leaves=20,
)
hostile_values = st.one_of(
    yaml_values,
    st.builds(alias_bomb, st.integers(2, 12), st.integers(1, 12)),
    st.integers(1, 200).map(lambda depth: "[" * depth + "]" * depth),
    st.just("&x [*x]"),
)
SCENE_KEYS = ["map", "metres_per_pixel", "labels", "spawn", "goals", "agent_radius_px", "name"]


@SETTINGS
@given(
    st.dictionaries(st.sampled_from(SCENE_KEYS), hostile_values, max_size=6),
    st.booleans(),
)
def test_hostile_scene_yaml(tmp_path_factory, entries: dict[str, str], valid_map: bool) -> None:
    folder = tmp_path_factory.mktemp("scene")
    (folder / "m.png").write_bytes(cv2.imencode(".png", np.zeros((20, 30), np.uint8))[1])
    if valid_map:
        entries = {**entries, "map": "m.png"}
    path = folder / "s.yaml"
    path.write_text("".join(f"{k}: {v}\n" for k, v in entries.items()))
    result = refused_or_done(lambda: load_scene(path))
    assert isinstance(result, (Scene, NSPEnvError))


# -- label maps ------------------------------------------------------------------------------
def png(width: int, height: int, payload: bytes, depth: int, colour: int) -> bytes:
    """A PNG whose header claims ``width x height`` and whose data is ``payload``."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0)
    data = chunk(b"IDAT", zlib.compress(payload))
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + data + chunk(b"IEND", b"")


label_maps = st.one_of(
    st.builds(
        png,
        st.integers(1, 2**31 - 1),
        st.integers(1, 2**31 - 1),
        st.binary(max_size=200),
        st.sampled_from([1, 8, 16]),
        st.sampled_from([0, 2, 3, 4, 6]),
    ),
    st.binary(max_size=300),
    st.builds(
        lambda a: cv2.imencode(".png", a)[1].tobytes(),
        st.integers(1, 40)
        .flatmap(
            lambda h: st.lists(
                st.lists(st.integers(0, 255), min_size=5, max_size=5), min_size=h, max_size=h
            )
        )
        .map(lambda rows: np.array(rows, np.uint8)),
    ),
)


@settings(SETTINGS, max_examples=20)
@given(label_maps)
def test_hostile_label_map(tmp_path_factory, image: bytes) -> None:
    folder = tmp_path_factory.mktemp("map")
    (folder / "m.png").write_bytes(image)
    labels = "{" + ", ".join(f"{v}: free" for v in range(256)) + "}"
    path = folder / "s.yaml"
    path.write_text(f"map: m.png\nmetres_per_pixel: 0.04\nlabels: {labels}\n")
    result = refused_or_done(lambda: load_scene(path))
    assert isinstance(result, (Scene, NSPEnvError))


# -- reset options ---------------------------------------------------------------------------
@functools.cache
def corridor_env():
    return crowd_v0.parallel_env(scene="corridor", n_agents=3, crowd_model="sf25")


arrays = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64).map(lambda v: np.full((3, 2), v)),
    st.lists(st.lists(st.one_of(st.floats(), st.text(max_size=3), st.none()), max_size=3)),
    st.text(max_size=10),
    st.booleans().map(lambda b: np.full((3, 2), b)),
    st.integers(-(10**30), 10**30).map(lambda v: [[v, v]] * 3),
    st.floats(-1e4, 1e4).map(lambda v: torch.full((3, 2), v, requires_grad=True)),
)
option_dicts = st.dictionaries(
    st.sampled_from(["positions_px", "goals_px", "velocities_px", "histories_px"]),
    arrays,
    max_size=3,
)
seeds = st.one_of(
    st.none(),
    st.integers(-(2**70), 2**70),
    st.floats(),
    st.text(max_size=5),
    st.booleans(),
)


@SETTINGS
@given(seeds, st.one_of(option_dicts, st.lists(st.integers(), max_size=3), st.text(max_size=5)))
def test_hostile_reset(seed, options) -> None:
    env = corridor_env()
    result = refused_or_done(lambda: env.reset(seed=seed, options=options))
    if not isinstance(result, NSPEnvError):
        observations, _ = result
        assert all(np.isfinite(o).all() for o in observations.values())
        _, rewards, *_ = env.step({a: np.zeros(2) for a in env.agents})
        assert all(np.isfinite(r) for r in rewards.values())


# -- checkpoint headers ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_tensors() -> dict[str, torch.Tensor]:
    torch.manual_seed(0)
    return {f"nsp.{k}": v.contiguous() for k, v in NSPModel(TINY).state_dict().items()}


config_values = st.one_of(
    st.integers(-(2**40), 2**40),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.booleans(),
    st.none(),
    st.lists(st.integers(-5, 5000), max_size=10),
)


@SETTINGS
@given(
    st.dictionaries(st.sampled_from(list(TINY.to_dict())), config_values, max_size=4),
    st.integers(0, 300),
)
def test_hostile_checkpoint_config(tmp_path_factory, tiny_tensors, changes, depth) -> None:
    path = tmp_path_factory.mktemp("ckpt") / "c.safetensors"
    config = json.dumps({**TINY.to_dict(), **changes})
    if depth:
        config = "[" * depth + config + "]" * depth
    meta = {"format": "nsp-env/nsp", "schema_version": "1", "config": config, "card": "{}"}
    save_file(tiny_tensors, str(path), metadata=meta)
    result = refused_or_done(lambda: load_nsp(path))
    assert isinstance(result, (tuple, NSPEnvError))


headers = st.recursive(
    st.one_of(st.integers(), st.text(max_size=5), st.none(), st.booleans()),
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=5), inner, max_size=4)
    ),
    max_leaves=30,
)


@SETTINGS
@given(
    st.one_of(
        headers.map(lambda h: json.dumps(h).encode()),
        st.integers(1, 5000).map(lambda d: b'{"x": ' + b"[" * d + b"]" * d + b"}"),
        st.binary(max_size=200),
    ),
    st.one_of(st.none(), st.integers(0, 2**64 - 1)),
)
def test_hostile_checkpoint_header(tmp_path_factory, header: bytes, claimed_size) -> None:
    path = tmp_path_factory.mktemp("hdr") / "h.safetensors"
    size = len(header) if claimed_size is None else claimed_size
    path.write_bytes(size.to_bytes(8, "little") + header + bytes(16))
    result = refused_or_done(lambda: load_nsp(path))
    assert isinstance(result, NSPEnvError)  # none of these is a valid NSP checkpoint


def test_a_valid_checkpoint_survives_the_same_checks(tmp_path: Path) -> None:
    # The properties above accept success; make sure success is reachable at all.
    path = save_nsp(tmp_path / "ok.safetensors", NSPModel(TINY))
    assert not isinstance(refused_or_done(lambda: load_nsp(path)), NSPEnvError)
