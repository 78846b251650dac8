"""ETH/UCY in the Social-GAN leave-one-out split: ``eth_ucy/sgan/<fold>/{train,val,test}/*.txt``.

Each line is ``frame<TAB>ped<TAB>x<TAB>y``: frame numbers stepping by 10 (2.5 fps, 0.4 s), world
positions in **metres**. Windows follow the Social-GAN convention: the file's distinct frames are
listed in order and every run of 20 consecutive ones (start every ``stride`` frames, 1 by
default) is a window; pedestrians present at all 20 are predicted, windows need at least two of
them (Social-GAN's ``num_peds_considered > min_ped`` with ``min_ped = 1``). Every other
pedestrian present at a frame is a context neighbour.

The model runs in the pixel space of the scene's map (spec 1.2): `sgan_to_pixels` converts a
batch with Y-net's homographies (``eth_ucy/homography/<scene>_H.txt``, pixel -> world). World ->
pixel is ``inv(H) @ [x, y, 1]`` divided by its third coordinate; for eth and hotel the result is
(row, col) and is swapped to (x = col, y = row). ADE/FDE on ETH/UCY are reported in metres: keep
the metre batch (``units == "m"``) for scoring, or convert predictions back with
`Homography.pixel_to_world`.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import torch

from nsp_env.datasets.errors import DatasetError, dataset_root, require_dir, require_file
from nsp_env.datasets.neighbours import AgentTable, window_neighbours, windows_from_table
from nsp_env.datasets.textio import check_integer, check_unique_and_ordered, read_table
from nsp_env.datasets.windows import PEDESTRIAN, WINDOW_LEN, WindowBatch

SGAN_FOLDS = ("eth", "hotel", "univ", "zara1", "zara2")
#: Source frame numbers per 0.4 s step in the Social-GAN files.
SGAN_FRAME_STEP = 10

#: Social-GAN file stem (without _train / _val) -> scene name of the maps and homographies.
SGAN_SCENES: dict[str, str] = {
    "biwi_eth": "eth",
    "biwi_hotel": "hotel",
    "students001": "students001",
    "students003": "students003",
    "uni_examples": "uni_examples",
    "crowds_zara01": "zara1",
    "crowds_zara02": "zara2",
    "crowds_zara03": "zara3",
}
#: Test scenes of each leave-one-out fold (the Social-GAN split) -> the fold.
TEST_SCENE_FOLD: dict[str, str] = {
    "eth": "eth",
    "hotel": "hotel",
    "students001": "univ",
    "students003": "univ",
    "zara1": "zara1",
    "zara2": "zara2",
}
#: Scenes whose homography works on (row, col) instead of (x, y) (data README).
SWAPPED_SCENES = frozenset({"eth", "hotel"})

_FIX = (
    "each line must be 'frame<TAB>ped<TAB>x<TAB>y' (metres), sorted by frame, "
    "one row per (frame, ped)"
)


def sgan_scene(file_stem: str) -> str:
    """Scene of a Social-GAN file: ``"crowds_zara01_train"`` -> ``"zara1"``."""
    stem = file_stem
    for suffix in ("_train", "_val", "_test"):
        stem = stem.removesuffix(suffix)
    if stem not in SGAN_SCENES:
        raise DatasetError(
            f"unknown Social-GAN file {file_stem!r}; known stems: {', '.join(SGAN_SCENES)}",
            fix="keep the original Social-GAN file names",
        )
    return SGAN_SCENES[stem]


def read_sgan_file(path: str | os.PathLike) -> AgentTable:
    """One Social-GAN file as an `AgentTable` in metres.

    ``time`` is the rank of the frame among the file's distinct frames (the Social-GAN window
    convention). Raises `DatasetError` naming the file and line for a malformed line, an empty
    file, duplicate ``(frame, ped)`` rows or frames out of order.
    """
    path = Path(path)
    what = "Social-GAN ETH/UCY file"
    data, lines = read_table(path, 4, what, _FIX)
    frame = check_integer(data[:, 0], lines, path, what, "frame", _FIX)
    ped = check_integer(data[:, 1], lines, path, what, "ped id", _FIX)
    check_unique_and_ordered(frame, ped, lines, path, what, _FIX, order="global")
    _, rank = np.unique(frame, return_inverse=True)
    return AgentTable.build(
        video=sgan_scene(path.stem),
        time=rank,
        frame=frame,
        track=ped,
        xy=data[:, 2:4],
        label=np.full(len(frame), PEDESTRIAN),
        units="m",
        frame_step=SGAN_FRAME_STEP,
        source="sgan",
    )


def sgan_windows(
    table: AgentTable,
    stride: int = 1,
    min_agents: int = 2,
    with_neighbours: bool = True,
    context_radius: float | None = None,
) -> WindowBatch:
    """Social-GAN windows of one file (metres); see the module docstring for the rules.

    ``start_frame`` holds the source frame number of every window's first frame;
    ``context_radius`` (metres) as in `nsp_env.datasets.neighbours.build_neighbours`.
    """
    if stride < 1:
        raise ValueError("stride must be >= 1")
    n_steps = int(table.time.max()) + 1 if len(table) else 0
    starts = np.arange(0, max(n_steps - WINDOW_LEN + 1, 0), stride, dtype=np.int64)
    win = windows_from_table(table, starts, WINDOW_LEN, None, min_agents)
    if with_neighbours:
        pos, nb = window_neighbours(table, win, context_radius)
    else:
        pos, nb = table.xy[win.agent_rows], None
    return WindowBatch.from_numpy(
        positions=pos,
        units="m",
        scene_names=[table.video],
        scene_index=np.zeros(len(pos), np.int64),
        window_id=win.agent_window,
        start_frame=table.frame[win.agent_rows[:, 0]] if len(pos) else np.zeros(0, np.int64),
        track_id=win.agent_track,
        has_neighbours=np.full(len(pos), with_neighbours),
        neighbours=nb,
        frame_step=table.frame_step,
    )


def sgan_files(root: str | os.PathLike | None, fold: str, split: str) -> list[Path]:
    """Sorted files of ``eth_ucy/sgan/<fold>/<split>``."""
    if fold not in SGAN_FOLDS:
        raise ValueError(f"fold must be one of {SGAN_FOLDS}, got {fold!r}")
    if split not in ("train", "val", "test"):
        raise ValueError(f"split must be train, val or test, got {split!r}")
    d = dataset_root(root) / "eth_ucy" / "sgan" / fold / split
    require_dir(d, f"Social-GAN {fold}/{split}")
    files = sorted(d.glob("*.txt"))
    if not files:
        raise DatasetError("no .txt files", d, fix="re-download the Social-GAN split")
    return files


def load_sgan(
    root: str | os.PathLike | None = None,
    fold: str = "eth",
    split: str = "test",
    stride: int = 1,
    min_agents: int = 2,
    with_neighbours: bool = True,
    context_radius: float | None = None,
) -> WindowBatch:
    """All windows of one fold's split, world **metres** (velocities m/s at dt = 0.4 s).

    Scenes are named after the maps (``"eth"``, ``"zara1"``, ...). Use `sgan_to_pixels` for the
    pixel space the NSP model runs in. With stride 1 the training splits hold ~20 M neighbour
    edges (~1 GB); pass ``context_radius`` (metres) or ``stride`` > 1 to shrink them.
    """
    files = sgan_files(root, fold, split)
    return WindowBatch.concat(
        [
            sgan_windows(read_sgan_file(f), stride, min_agents, with_neighbours, context_radius)
            for f in files
        ]
    )


# ------------------------------------------------------------------------------ homographies


@dataclasses.dataclass(frozen=True)
class Homography:
    """Y-net's pixel -> world homography of one ETH/UCY scene.

    Attributes:
        scene: scene name (``"eth"``, ``"zara1"``, ...).
        matrix: ``[3, 3]`` float64, world ``~ matrix @ [u, v, 1]`` with ``(u, v)`` the pixel in
            the homography's own order.
        swap_xy: the homography's pixel order is (row, col) (eth, hotel), so ``(u, v) = (y, x)``.
    """

    scene: str
    matrix: np.ndarray
    swap_xy: bool

    def world_to_pixel(self, xy_m: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """``[..., 2]`` metres -> ``[..., 2]`` pixels ``(x = col, y = row)``."""
        return self._apply(np.linalg.inv(self.matrix), xy_m, swap_out=self.swap_xy)

    def pixel_to_world(self, xy_px: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """``[..., 2]`` pixels ``(x = col, y = row)`` -> ``[..., 2]`` metres."""
        return self._apply(self.matrix, xy_px, swap_in=self.swap_xy)

    @staticmethod
    def _apply(
        m: np.ndarray,
        pts: np.ndarray | torch.Tensor,
        swap_in: bool = False,
        swap_out: bool = False,
    ) -> np.ndarray | torch.Tensor:
        if isinstance(pts, torch.Tensor):
            mt = torch.as_tensor(m, dtype=torch.float64, device=pts.device)
            p = pts.to(torch.float64)
            if swap_in:
                p = p.flip(-1)
            h = torch.cat([p, torch.ones_like(p[..., :1])], dim=-1) @ mt.T
            out = h[..., :2] / h[..., 2:3]
            return (out.flip(-1) if swap_out else out).to(pts.dtype)
        p = np.asarray(pts, dtype=np.float64)
        if swap_in:
            p = p[..., ::-1]
        h = np.concatenate([p, np.ones((*p.shape[:-1], 1))], axis=-1) @ m.T
        out = h[..., :2] / h[..., 2:3]
        return np.ascontiguousarray(out[..., ::-1]) if swap_out else out


def load_homography(scene: str, root: str | os.PathLike | None = None) -> Homography:
    """The homography of ``scene`` (a map scene name or a Social-GAN file stem)."""
    name = scene if scene in SGAN_SCENES.values() else sgan_scene(scene)
    path = dataset_root(root) / "eth_ucy" / "homography" / f"{name}_H.txt"
    require_file(path, f"homography of {name}")
    fix = "the file must hold 3 lines of 3 numbers (pixel -> world)"
    m, _ = read_table(path, 3, "homography file", fix)
    if m.shape != (3, 3):
        raise DatasetError(f"expected a 3x3 matrix, got {m.shape}", path, fix=fix)
    if abs(np.linalg.det(m)) < 1e-12:
        raise DatasetError("the homography is singular", path, fix=fix)
    return Homography(name, m, name in SWAPPED_SCENES)


def sgan_to_pixels(batch: WindowBatch, root: str | os.PathLike | None = None) -> WindowBatch:
    """The same windows in the pixel space of each scene's map (``units == "px"``).

    Positions and goals are mapped point by point. Velocities are re-derived so they stay
    backward differences in pixels: a velocity ``v`` at ``p`` becomes
    ``(H(p) - H(p - v dt)) / dt`` (exact for the agents' own finite differences, and 0 stays 0).
    """
    if batch.units != "m":
        raise ValueError(f"expected a batch in metres, got units {batch.units!r}")
    pos = batch.positions.clone().to(torch.float64)
    nb_pos = batch.neighbour_positions.to(torch.float64)
    nb_vel = batch.neighbour_velocities.to(torch.float64)
    new_pos = torch.empty_like(pos)
    new_nb_pos = torch.empty_like(nb_pos)
    new_nb_vel = torch.empty_like(nb_vel)
    edge_scene = batch.scene_index[batch.neighbour_agent]
    for i, scene in enumerate(batch.scene_names):  # a handful of scenes, each fully vectorised
        h = load_homography(scene, root)
        a = batch.scene_index == i
        new_pos[a] = h.world_to_pixel(pos[a])
        e = edge_scene == i
        p = nb_pos[e]
        new_nb_pos[e] = h.world_to_pixel(p)
        prev = h.world_to_pixel(p - nb_vel[e] * batch.dt)
        new_nb_vel[e] = (new_nb_pos[e] - prev) / batch.dt
    goals = None
    if batch.goals_ynet is not None:
        goals = torch.empty_like(batch.goals_ynet, dtype=torch.float64)
        for i, scene in enumerate(batch.scene_names):
            h = load_homography(scene, root)
            a = batch.scene_index == i
            goals[:, a] = h.world_to_pixel(batch.goals_ynet[:, a].to(torch.float64))
    return dataclasses.replace(
        batch,
        units="px",
        positions=new_pos.to(torch.float32),
        neighbour_positions=new_nb_pos.to(torch.float32),
        neighbour_velocities=new_nb_vel.to(torch.float32),
        goals_ynet=None if goals is None else goals.to(torch.float32),
    )
