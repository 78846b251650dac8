"""Scenes: built-ins, SDD and ETH/UCY loaders, custom YAML scenes, the loader and validation."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from nsp_env.scenes import (
    BUILTIN_SCENES,
    SDD_LABELS,
    DatasetNotFoundError,
    LabelSpec,
    Scene,
    SceneError,
    Terrain,
    list_scenes,
    load_custom_scene,
    load_eth_ucy_scene,
    load_scene,
    load_sdd_scene,
)
from nsp_env.scenes.builtin import FLOOR, WALL
from nsp_env.scenes.eth_ucy import ETH_BLOCKED, ETH_WALKABLE
from nsp_env.scenes.sdd import (
    DEFAULT_SDD_METRES_PER_PIXEL,
    SDD_GRASS,
    SDD_ROAD,
    SDD_STRUCTURE,
    SDD_TREE,
    SDD_WALKWAY,
)

SDD_ROLES = {
    SDD_WALKWAY: Terrain.FREE,
    SDD_ROAD: Terrain.FREE,
    SDD_STRUCTURE: Terrain.OBSTACLE,
    SDD_GRASS: Terrain.WEAK,
    SDD_TREE: Terrain.OBSTACLE,
}


# -- built-ins --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("name", "size"),
    [("plaza", (1500, 1000)), ("corridor", (1500, 300)), ("crossing", (1200, 1200))],
)
def test_builtin_sizes_units_and_entries(name: str, size: tuple[int, int]) -> None:
    scene = load_scene(name)
    assert scene.name == name
    assert (scene.width, scene.height) == size
    assert scene.metres_per_pixel == pytest.approx(0.04)
    assert scene.agent_radius_px == 7.5  # 0.3 m
    assert scene.hyperparameter_set == "sdd"
    assert scene.homography is None
    for mask in (scene.spawn_mask, scene.goal_mask):
        assert mask.any()
        assert not (mask & scene.obstacle_mask).any()
    assert load_scene(name) is scene  # cached
    assert not scene.labels.flags.writeable  # the cached copy cannot be changed


def test_builtin_names_listed() -> None:
    assert BUILTIN_SCENES == ("plaza", "corridor", "crossing")
    assert list_scenes()[:3] == list(BUILTIN_SCENES)


def test_plaza_uses_sdd_labels_with_plenty_of_walkway() -> None:
    scene = load_scene("plaza")
    assert dict(scene.label_specs) == SDD_LABELS
    assert {v: s.terrain for v, s in scene.label_specs.items()} == SDD_ROLES
    assert set(np.unique(scene.labels)) == set(SDD_ROLES)  # every SDD class appears
    free = scene.terrain == Terrain.FREE
    assert free.mean() > 0.25
    assert (~scene.obstacle_mask).mean() > 0.75


def test_plaza_has_free_entries_on_every_side() -> None:
    scene = load_scene("plaza")
    free = scene.terrain == Terrain.FREE
    band = 60
    sides = {
        "top": (free[0, :], scene.spawn_mask[:band, :]),
        "bottom": (free[-1, :], scene.spawn_mask[-band:, :]),
        "left": (free[:, 0], scene.spawn_mask[:, :band]),
        "right": (free[:, -1], scene.spawn_mask[:, -band:]),
    }
    for side, (edge, spawn) in sides.items():
        assert edge.sum() >= 40, f"no walkable entry wider than an agent on the {side} border"
        assert spawn.any(), side
    inner = scene.spawn_mask[band:-band, band:-band]
    assert not inner.any()  # spawns only at the border band


def test_corridor_layout() -> None:
    scene = load_scene("corridor")
    obstacle = scene.obstacle_mask
    assert obstacle[0, :].all() and obstacle[-1, :].all()  # walls top and bottom
    assert set(scene.label_specs) == {FLOOR, WALL}
    assert scene.label_specs[FLOOR].terrain == Terrain.FREE
    assert scene.label_specs[WALL].terrain == Terrain.OBSTACLE
    interior = obstacle[40:-40, 100:-100]
    assert interior.any()  # pillars
    cols = np.nonzero(scene.goal_mask)[1]
    assert cols.min() == 0 and cols.max() == scene.width - 1
    assert ((cols < 60) | (cols >= scene.width - 60)).all()  # goals at the two ends
    start_cols = np.nonzero(scene.spawn_mask)[1]
    reach = int(0.3 * scene.width)  # starts fill the outer 30 % at each end
    assert ((start_cols < reach) | (start_cols >= scene.width - reach)).all()
    assert (start_cols < 60).any() and (start_cols >= scene.width - 60).any()
    assert not (scene.spawn_mask & scene.obstacle_mask).any()


def test_crossing_layout() -> None:
    scene = load_scene("crossing")
    obstacle = scene.obstacle_mask
    h, w = obstacle.shape
    assert obstacle[0, 0] and obstacle[0, -1] and obstacle[-1, 0] and obstacle[-1, -1]
    assert not obstacle[h // 2, :].any() and not obstacle[:, w // 2].any()
    spawn, goal = scene.spawn_mask, scene.goal_mask
    for end in (goal[:60, :], goal[-60:, :], goal[:, :60], goal[:, -60:]):
        assert end.any()
    assert not goal[60:-60, 60:-60].any()  # goals at the four corridor mouths
    for arm in (spawn[:60, :], spawn[-60:, :], spawn[:, :60], spawn[:, -60:]):
        assert arm.any()
    core = 240  # starts keep out of the central square, so flows meet there
    assert not spawn[h // 2 - core : h // 2 + core, w // 2 - core : w // 2 + core].any()


# -- SDD --------------------------------------------------------------------------------------
def test_sdd_coupa_0(data_root: Path) -> None:
    scene = load_scene("sdd/coupa_0", root=data_root)
    assert scene.name == "sdd/coupa_0"
    mask = cv2.imread(str(data_root / "sdd" / "masks" / "coupa_0_mask.png"), cv2.IMREAD_UNCHANGED)
    assert scene.labels.shape == mask.shape[:2]
    np.testing.assert_array_equal(scene.labels, mask if mask.ndim == 2 else mask[..., 0])
    assert {v: s.terrain for v, s in scene.label_specs.items()} == SDD_ROLES
    assert scene.metres_per_pixel == pytest.approx(0.027995674)  # H_SDD.txt, row "A"
    assert scene.agent_radius_px == 15.0
    assert scene.hyperparameter_set == "sdd"
    assert scene.background is not None and scene.background.shape == (*mask.shape[:2], 3)
    assert not (scene.spawn_mask & scene.obstacle_mask).any()


def test_sdd_scale_fallbacks(data_root: Path, tmp_path: Path) -> None:
    # coupa_2 is missing from H_SDD.txt, so the scale comes from estimated_scales.yaml.
    assert load_sdd_scene("coupa_2", root=data_root).metres_per_pixel == pytest.approx(0.024)
    # A bare folder of masks (synthetic here) falls back to the default scale, no background.
    (tmp_path / "sdd" / "masks").mkdir(parents=True)
    labels = np.full((40, 50), SDD_WALKWAY, np.uint8)
    labels[10:20, 10:20] = SDD_STRUCTURE
    cv2.imwrite(str(tmp_path / "sdd" / "masks" / "toy_3_mask.png"), labels)
    scene = load_sdd_scene("toy_3", root=tmp_path)
    assert scene.metres_per_pixel == DEFAULT_SDD_METRES_PER_PIXEL
    assert scene.background is None
    assert list_scenes(root=tmp_path) == [*BUILTIN_SCENES, "sdd/toy_3"]


def test_list_scenes_finds_datasets(data_root: Path) -> None:
    names = list_scenes(root=data_root)
    assert "sdd/coupa_0" in names and "eth_ucy/zara2" in names and "eth_ucy/eth" in names


# -- ETH/UCY ----------------------------------------------------------------------------------
_TRAJECTORIES = {"zara2": "zara2/test/crowds_zara02.txt", "eth": "eth/test/biwi_eth.txt"}


@pytest.mark.parametrize("name", ["zara2", "eth"])
def test_eth_ucy_homography(data_root: Path, name: str) -> None:
    scene = load_scene(f"eth_ucy/{name}", root=data_root)
    assert scene.homography is not None
    assert scene.homography_swap_xy == (name == "eth")
    assert scene.hyperparameter_set == name
    assert scene.agent_radius_px == pytest.approx(0.2 / scene.metres_per_pixel)
    assert 0.01 < scene.metres_per_pixel < 0.1

    rng = np.random.default_rng(0)
    px = rng.uniform([0, 0], [scene.width, scene.height], size=(500, 2))
    back = scene.metres_to_pixels(scene.pixels_to_metres(px))
    assert np.abs(back - px).max() < 1e-6

    world = np.loadtxt(data_root / "eth_ucy" / "sgan" / _TRAJECTORIES[name])[:, 2:4]
    walkable = scene.is_walkable(scene.metres_to_pixels(world))
    assert walkable.mean() > 0.95


def test_eth_ucy_names_and_sets(data_root: Path) -> None:
    expected = {
        "hotel": ("hotel", True),
        "students001": ("univ", False),
        "students003": ("univ", False),
        "uni_examples": ("univ", False),
        "zara1": ("zara1", False),
        "zara3": ("zara2", False),
    }
    for name, (hyper, swap) in expected.items():
        scene = load_eth_ucy_scene(name, root=data_root)
        assert scene.name == f"eth_ucy/{name}"
        assert (scene.hyperparameter_set, scene.homography_swap_xy) == (hyper, swap)
        assert scene.label_specs[ETH_WALKABLE].terrain == Terrain.FREE
        assert scene.label_specs[ETH_BLOCKED].terrain == Terrain.OBSTACLE
    assert load_scene("eth_ucy/hotel", root=data_root).background is not None
    assert load_scene("eth_ucy/zara1", root=data_root).background is None


def test_eth_ucy_map_threshold(tmp_path: Path) -> None:
    # A map re-saved as 0/255 still reads as blocked/walkable (synthetic data).
    (tmp_path / "eth_ucy" / "maps" / "zara1").mkdir(parents=True)
    (tmp_path / "eth_ucy" / "homography").mkdir(parents=True)
    grid = np.zeros((30, 40), np.uint8)
    grid[5:25, 5:35] = 255
    cv2.imwrite(str(tmp_path / "eth_ucy" / "maps" / "zara1" / "oracle.png"), grid)
    np.savetxt(tmp_path / "eth_ucy" / "homography" / "zara1_H.txt", np.diag([0.05, -0.05, 1.0]))
    scene = load_eth_ucy_scene("zara1", root=tmp_path)
    assert set(np.unique(scene.labels)) == {ETH_BLOCKED, ETH_WALKABLE}
    assert scene.metres_per_pixel == pytest.approx(0.05)
    assert scene.agent_radius_px == pytest.approx(4.0)


# -- loader -----------------------------------------------------------------------------------
def test_loader_forms_and_errors(tmp_path: Path) -> None:
    scene = load_scene("corridor")
    assert load_scene(scene) is scene
    with pytest.raises(SceneError, match="unknown scene 'nowhere'") as info:
        load_scene("nowhere")
    assert "plaza, corridor, crossing" in str(info.value)
    assert "sdd/<video>" in str(info.value) and "eth_ucy/<scene>" in str(info.value)
    with pytest.raises(SceneError, match="did you mean 'eth_ucy/zara2'"):
        load_scene("zara2")
    # A data folder without the dataset: the error says how to point at it.
    with pytest.raises(DatasetNotFoundError, match="NSP_DATA"):
        load_scene("sdd/coupa_0", root=tmp_path)
    with pytest.raises(DatasetNotFoundError, match="NSP_DATA"):
        load_scene("eth_ucy/zara2", root=tmp_path / "missing")
    with pytest.raises(FileNotFoundError):  # also catchable as a missing-data error
        load_scene("eth_ucy/zara2", root=tmp_path)
    with pytest.raises(SceneError, match="not of the form"):
        load_scene("sdd/../../etc", root=tmp_path)
    with pytest.raises(SceneError, match="unknown ETH/UCY scene"):
        load_scene("eth_ucy/atlantis", root=tmp_path)
    assert list_scenes(root=tmp_path) == list(BUILTIN_SCENES)


# -- custom YAML ------------------------------------------------------------------------------
FLOOR_V, WALL_V, LAWN_V = 0, 1, 2
_DROP = object()  # an override that removes the key


def _write_map(path: Path, labels: np.ndarray) -> None:
    assert cv2.imwrite(str(path), labels)


def _custom(tmp_path: Path, **overrides: object) -> Path:
    """A valid 100x60 scene: walls around, an opening left and right, a lawn patch."""
    labels = np.full((60, 100), FLOOR_V, np.uint8)
    labels[:5, :] = labels[-5:, :] = WALL_V
    labels[20:40, 40:60] = LAWN_V
    map_path = tmp_path / "hall.png"
    if not map_path.exists():
        _write_map(map_path, labels)
    data: dict[str, object] = {
        "map": "hall.png",
        "metres_per_pixel": 0.05,
        "labels": {
            FLOOR_V: {"name": "floor", "terrain": "free"},
            WALL_V: {"name": "wall", "terrain": "obstacle", "colour": [90, 90, 90]},
            LAWN_V: {"name": "lawn", "terrain": "weak"},
        },
        "agent_radius_m": 0.25,
        "spawn": [[0, 10, 10, 50]],
        "goals": "boundary",
    }
    data.update(overrides)
    data = {k: v for k, v in data.items() if v is not _DROP}
    yaml_path = tmp_path / "hall.yaml"
    yaml_path.write_text(yaml.safe_dump(data))
    return yaml_path


def test_custom_scene_loads(tmp_path: Path) -> None:
    path = _custom(tmp_path, hyperparameter_set="zara1", boundary_width_px=10)
    scene = load_scene(path)
    assert scene.name == "custom/hall"
    assert (scene.width, scene.height) == (100, 60)
    assert scene.metres_per_pixel == 0.05
    assert scene.agent_radius_px == pytest.approx(5.0)
    assert scene.hyperparameter_set == "zara1"
    assert scene.label_specs[WALL_V] == LabelSpec(WALL_V, "wall", Terrain.OBSTACLE, (90, 90, 90))
    assert scene.weak_mask[30, 50] and scene.obstacle_mask[0, 0]
    rows, cols = np.nonzero(scene.spawn_mask)
    assert cols.max() < 10 and rows.min() >= 10 and rows.max() < 50
    assert scene.goal_mask[30, 0] and scene.goal_mask[30, 99] and not scene.goal_mask[30, 10]
    assert load_scene(str(path)).name == "custom/hall"


def test_custom_scene_background_and_colour_png(tmp_path: Path) -> None:
    labels = np.full((60, 100), FLOOR_V, np.uint8)
    labels[:5, :] = WALL_V
    _write_map(tmp_path / "hall.png", np.dstack([labels] * 3))  # grey saved as colour: fine
    bg = np.zeros((60, 100, 3), np.uint8)
    bg[..., 2] = 200  # red in cv2's BGR order
    _write_map(tmp_path / "bg.png", bg)
    scene = load_custom_scene(_custom(tmp_path, background="bg.png", agent_radius_m=_DROP))
    assert scene.background is not None and scene.background[0, 0].tolist() == [200, 0, 0]
    # The metric default for the "sdd" set: 0.3 m at the map's scale, not 15 px at any scale.
    assert scene.agent_radius_px == pytest.approx(0.3 / scene.metres_per_pixel)


def test_custom_labels_without_colour_differ_by_name_and_shade(tmp_path: Path) -> None:
    """Roads unlike walkways and trees unlike buildings on a user's map; two unnamed labels of
    one terrain in different shades; an explicit colour wins."""
    labels = np.full((60, 100), 0, np.uint8)
    for value in range(1, 8):
        labels[:, value * 10 : value * 10 + 10] = value
    _write_map(tmp_path / "hall.png", labels)
    table = {
        0: {"name": "walkway", "terrain": "free"},
        1: {"name": "service road", "terrain": "free"},
        2: {"name": "tree", "terrain": "obstacle"},
        3: {"name": "building", "terrain": "obstacle"},
        4: "obstacle",
        5: "obstacle",
        6: {"name": "Grass_Lawn", "terrain": "weak"},
        7: {"name": "road", "terrain": "free", "colour": [1, 2, 3]},
    }
    scene = load_custom_scene(_custom(tmp_path, labels=table))
    colour = {v: spec.colour for v, spec in scene.label_specs.items()}
    assert colour[0] == SDD_LABELS[1].colour and colour[1] == SDD_LABELS[2].colour  # SDD's
    assert colour[2] == SDD_LABELS[5].colour and colour[3] == SDD_LABELS[3].colour
    assert colour[4] != colour[5] and colour[6] == SDD_LABELS[4].colour
    assert colour[7] == (1, 2, 3)
    assert len({colour[v] for v in range(7)}) == 7
    # The rendered map shows them: one colour per stripe.
    rgb = scene.colour_map()
    assert [tuple(rgb[30, v * 10 + 5]) for v in range(8)] == [colour[v] for v in range(8)]


def _expect_error(path: Path, *fragments: str) -> None:
    with pytest.raises(SceneError) as info:
        load_custom_scene(path)
    message = str(info.value)
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message, message


def test_custom_missing_files(tmp_path: Path) -> None:
    _expect_error(tmp_path / "none.yaml", "not found")
    _expect_error(_custom(tmp_path, map="elsewhere.png"), "elsewhere.png", "not found")
    (tmp_path / "junk.png").write_text("not a png")
    _expect_error(_custom(tmp_path, map="junk.png"), "not a readable image")
    _expect_error(_custom(tmp_path, background="nothing.png"), "nothing.png", "not found")


def test_custom_bad_yaml_and_keys(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("map: [unclosed\n")
    _expect_error(bad, "not valid YAML")
    _expect_error(_custom(tmp_path, metres_per_pixel=_DROP), "missing required keys", "metres_per")
    _expect_error(
        _custom(tmp_path, metres_per_pixel=_DROP, metres_per_pixle=0.05),
        "unknown keys",
        "did you mean 'metres_per_pixel'",
    )
    _expect_error(_custom(tmp_path, metres_per_pixel="abc"), "metres_per_pixel must be a positive")
    _expect_error(_custom(tmp_path, metres_per_pixel=-1.0), "metres_per_pixel must be a positive")
    _expect_error(_custom(tmp_path, labels=[1, 2]), "labels must be a mapping")
    _expect_error(_custom(tmp_path, agent_radius_px=10), "not both")
    _expect_error(_custom(tmp_path, hyperparameter_set="mars"), "hyperparameter_set 'mars'")


def test_custom_bad_labels(tmp_path: Path) -> None:
    lava = {
        FLOOR_V: {"name": "floor", "terrain": "lava"},
        WALL_V: {"terrain": "obstacle"},
        LAWN_V: {"terrain": "weak"},
    }
    _expect_error(_custom(tmp_path, labels=lava), "unknown terrain 'lava'", "free, obstacle, weak")
    partial = {FLOOR_V: {"terrain": "free"}, WALL_V: {"terrain": "obstacle"}}
    _expect_error(_custom(tmp_path, labels=partial), f"pixel values [{LAWN_V}]", "not declare")
    walls = {v: {"terrain": "obstacle"} for v in (FLOOR_V, WALL_V, LAWN_V)}
    _expect_error(_custom(tmp_path, labels=walls), "no walkable cell")
    bad_colour = {**partial, LAWN_V: {"terrain": "weak", "colour": [1, 2]}}
    _expect_error(_custom(tmp_path, labels=bad_colour), "colour of value 2")


def test_custom_bad_regions(tmp_path: Path) -> None:
    _expect_error(_custom(tmp_path, spawn=[[0, 0, 100, 5]]), "spawn", "entirely on obstacles")
    _expect_error(_custom(tmp_path, goals=[[200, 0, 300, 50]]), "goals", "outside the 100x60")
    _expect_error(_custom(tmp_path, goals=[[10, 10, 5, 20]]), "x0 < x1")
    _expect_error(_custom(tmp_path, spawn="everywhere"), "spawn must be 'boundary'")


def test_custom_boundary_without_walkable_border(tmp_path: Path) -> None:
    labels = np.full((60, 100), WALL_V, np.uint8)
    labels[20:40, 30:70] = FLOOR_V
    _write_map(tmp_path / "hall.png", labels)
    _expect_error(_custom(tmp_path, spawn="boundary", boundary_width_px=10), "'boundary'")


def test_custom_colour_channels_must_match(tmp_path: Path) -> None:
    labels = np.zeros((60, 100, 3), np.uint8)
    labels[..., 1] = WALL_V
    _write_map(tmp_path / "hall.png", labels)
    _expect_error(_custom(tmp_path), "differing colour channels")


def test_custom_background_size(tmp_path: Path) -> None:
    _write_map(tmp_path / "bg.png", np.zeros((10, 10, 3), np.uint8))
    _expect_error(_custom(tmp_path, background="bg.png"), "resize it to the map")


# -- Scene validation -------------------------------------------------------------------------
def _specs() -> dict[int, LabelSpec]:
    return {
        FLOOR_V: LabelSpec(FLOOR_V, "floor", Terrain.FREE, (200, 200, 200)),
        WALL_V: LabelSpec(WALL_V, "wall", Terrain.OBSTACLE, (80, 80, 80)),
    }


def test_scene_rejects_unknown_labels_and_blocked_maps() -> None:
    labels = np.full((10, 10), FLOOR_V, np.uint8)
    labels[0, 0] = 7
    everywhere = np.ones((10, 10), bool)
    with pytest.raises(SceneError, match=r"label values \[7\] are not declared"):
        Scene("bad", labels, _specs(), 0.05, everywhere, everywhere)
    walls = np.full((10, 10), WALL_V, np.uint8)
    with pytest.raises(SceneError, match="no walkable cell"):
        Scene("walls", walls, _specs(), 0.05, everywhere, everywhere)
    with pytest.raises(SceneError, match="metres_per_pixel"):
        Scene("scale", labels * 0, _specs(), 0.0, everywhere, everywhere)
