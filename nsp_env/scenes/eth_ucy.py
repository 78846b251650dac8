"""ETH/UCY scenes: Y-net's binary walkable maps with their pixel -> world homographies.

``eth_ucy/maps/<scene>/oracle.png`` (1 walkable, 0 not) and ``eth_ucy/homography/<scene>_H.txt``
(3x3, pixel -> metres). For eth and hotel the homography works on (row, col), so the scene sets
``homography_swap_xy`` (data README, "World <-> pixel"); the UCY scenes use (x=col, y=row).
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from nsp_env.scenes.scene import (
    DatasetNotFoundError,
    LabelSpec,
    Scene,
    SceneError,
    Terrain,
    border_entries,
    dataset_dir,
    reference_image,
)

# Raw label values of the oracle maps after thresholding (any value > 0 counts as walkable).
ETH_BLOCKED = 0
ETH_WALKABLE = 1

ETH_UCY_LABELS: dict[int, LabelSpec] = {
    ETH_BLOCKED: LabelSpec(ETH_BLOCKED, "blocked", Terrain.OBSTACLE, (90, 84, 80)),
    ETH_WALKABLE: LabelSpec(ETH_WALKABLE, "walkable", Terrain.FREE, (212, 204, 188)),
}

#: Scene -> (hyperparameter set of spec table 9.6, homography on (row, col)).
ETH_UCY_SCENES: dict[str, tuple[str, bool]] = {
    "eth": ("eth", True),
    "hotel": ("hotel", True),
    "students001": ("univ", False),
    "students003": ("univ", False),
    "uni_examples": ("univ", False),
    "zara1": ("zara1", False),
    "zara2": ("zara2", False),
    "zara3": ("zara2", False),
}

#: The file names the Social-GAN split uses for the same scenes.
ETH_UCY_ALIASES: dict[str, str] = {
    "biwi_eth": "eth",
    "biwi_hotel": "hotel",
    "crowds_zara01": "zara1",
    "crowds_zara02": "zara2",
    "crowds_zara03": "zara3",
}

#: Agent disc radius, metres (NSP paper, ETH/UCY).
ETH_UCY_AGENT_RADIUS_M = 0.2
#: Spawn/goal cells: walkable cells this close to the map border, metres.
ETH_UCY_ENTRY_BAND_M = 2.4


def _canonical(name: str) -> str:
    name = name.removeprefix("eth_ucy/")
    name = ETH_UCY_ALIASES.get(name, name)
    if name not in ETH_UCY_SCENES:
        raise SceneError(
            f"unknown ETH/UCY scene {name!r}; known: {', '.join(ETH_UCY_SCENES)} "
            f"(aliases: {', '.join(ETH_UCY_ALIASES)})"
        )
    return name


def _read_oracle(path: Path) -> np.ndarray:
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise SceneError(f"ETH/UCY map {path} could not be read as an image; re-download it")
    if raw.ndim == 3:
        # A grey map saved as colour carries the same value in every channel.
        if not all(np.array_equal(raw[..., 0], raw[..., c]) for c in range(1, raw.shape[2])):
            raise SceneError(f"ETH/UCY map {path} has differing colour channels; expected grey")
        raw = raw[..., 0]
    # The maps are 0/1, but a map re-saved as 0/255 (or anti-aliased) must not become
    # "undeclared labels": anything above 0 is walkable.
    return np.where(raw > 0, ETH_WALKABLE, ETH_BLOCKED).astype(np.uint8)


def homography_scale(
    homography: np.ndarray, xy_px: tuple[float, float], swap_xy: bool = False
) -> float:
    """Local scale of a pixel -> world homography at ``xy_px``, m/px.

    ``sqrt(|det J|)`` of the Jacobian ``J`` (central differences): the side of the square of
    ground one pixel covers there, i.e. the geometric mean of the scales along the two axes. It
    does not depend on whether the homography works on (x, y) or (row, col) except through where
    it is evaluated.
    """
    h = np.asarray(homography, dtype=np.float64)

    def world(p: np.ndarray) -> np.ndarray:
        q = p[..., ::-1] if swap_xy else p
        w = np.concatenate([q, np.ones((*q.shape[:-1], 1))], axis=-1) @ h.T
        return w[..., :2] / w[..., 2:3]

    c = np.asarray(xy_px, dtype=np.float64)
    eps = 0.5
    steps = np.array([[eps, 0.0], [0.0, eps]])
    jac = (world(c + steps) - world(c - steps)).T / (2 * eps)  # columns: d world / dx, d world / dy
    return float(np.sqrt(abs(np.linalg.det(jac))))


def list_eth_ucy_scenes(root: str | os.PathLike | None = None) -> list[str]:
    """Known scenes that have both a map and a homography under ``eth_ucy/``."""
    base = dataset_dir(root, "eth_ucy")
    return [
        s
        for s in ETH_UCY_SCENES
        if (base / "maps" / s / "oracle.png").is_file()
        and (base / "homography" / f"{s}_H.txt").is_file()
    ]


def load_eth_ucy_scene(name: str, root: str | os.PathLike | None = None) -> Scene:
    """Load ``name`` (``"zara2"``, ``"eth_ucy/zara2"`` or ``"crowds_zara02"``) as a `Scene`.

    ``metres_per_pixel`` is `homography_scale` at the map centre: the true local scale varies
    across the image for the perspective homographies (eth: 0.77x to 1.39x of it at the corners,
    hotel: 0.91x to 1.10x) and is uniform for the affine UCY ones. Positions
    should go through `Scene.pixels_to_metres`, which applies the full homography.
    ``agent_radius_px`` is 0.2 m at that scale. Spawn and goal cells are the walkable cells within
    2.4 m of the border (all walkable cells if none is). The background is
    ``eth_ucy/reference/<scene>.png`` (RGB) when present and of the map's size.
    """
    scene = _canonical(name)
    hyper, swap = ETH_UCY_SCENES[scene]
    base = dataset_dir(root, "eth_ucy")
    map_path = base / "maps" / scene / "oracle.png"
    h_path = base / "homography" / f"{scene}_H.txt"
    for path in (map_path, h_path):
        if not path.is_file():
            raise DatasetNotFoundError(f"ETH/UCY file {path} not found for scene {scene!r}")
    labels = _read_oracle(map_path)
    try:
        homography = np.loadtxt(h_path, dtype=np.float64)
    except ValueError as exc:
        raise SceneError(f"homography {h_path} is not a 3x3 table of numbers: {exc}") from exc
    if homography.shape != (3, 3) or not np.isfinite(homography).all():
        raise SceneError(f"homography {h_path} must be a finite 3x3 matrix, got {homography.shape}")

    height, width = labels.shape
    mpp = homography_scale(homography, (width / 2, height / 2), swap_xy=swap)

    walkable = labels == ETH_WALKABLE
    band_px = max(1, round(ETH_UCY_ENTRY_BAND_M / mpp))
    entries = border_entries(walkable, band_px)
    background = reference_image(base / "reference" / f"{scene}.png", labels.shape)

    return Scene(
        name=f"eth_ucy/{scene}",
        labels=labels,
        label_specs=ETH_UCY_LABELS,
        metres_per_pixel=mpp,
        spawn_mask=entries,
        goal_mask=entries,
        homography=homography,
        homography_swap_xy=swap,
        agent_radius_px=ETH_UCY_AGENT_RADIUS_M / mpp,
        hyperparameter_set=hyper,
        background=background,
    )
