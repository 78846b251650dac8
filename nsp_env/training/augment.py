"""The 8 dihedral augmentations of stage 1 (spec 6): 4 rotations x optional mirror, each about
every trajectory's own first point. Only positions change; neighbours are dropped (stage 1 uses
goal attraction alone)."""

from __future__ import annotations

import dataclasses

import torch

from nsp_env.datasets.windows import WindowBatch


def dihedral_matrices() -> torch.Tensor:
    """``[8, 2, 2]``: rotations by k * 90 degrees, then the same composed with x -> -x."""
    mats = []
    for mirror in (False, True):
        for k in range(4):
            c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][k]
            rot = torch.tensor([[c, -s], [s, c]], dtype=torch.float32)
            if mirror:
                rot = rot @ torch.tensor([[-1.0, 0.0], [0.0, 1.0]])
            mats.append(rot)
    return torch.stack(mats)


def augment_dihedral(batch: WindowBatch, generator: torch.Generator | None = None) -> WindowBatch:
    """Dihedral copies of every agent (no neighbours), transformed about its frame-0 point.

    Without a generator: all 8 copies (8 A agents). With one: a single random transform per
    agent (A agents), so that an epoch costs one pass and the 8 views are seen across epochs.
    """
    mats = dihedral_matrices().to(batch.positions)
    origin = batch.positions[:, :1]
    local = batch.positions - origin  # [A, T, 2]
    a = batch.num_agents
    if generator is None:
        copies = 8
        moved = torch.einsum("kij,atj->kati", mats, local) + origin[None]
    else:
        copies = 1
        pick = torch.randint(8, (a,), generator=generator)
        moved = torch.einsum("aij,atj->ati", mats[pick], local) + origin
    stacked = moved.reshape(copies * a, *batch.positions.shape[1:])
    reps = lambda t: t.repeat(copies, *([1] * (t.ndim - 1)))  # noqa: E731
    empty = batch.select(torch.zeros(0, dtype=torch.int64))
    return dataclasses.replace(
        batch,
        positions=stacked,
        valid=reps(batch.valid),
        scene_index=reps(batch.scene_index),
        window_id=torch.arange(copies * a),
        start_frame=reps(batch.start_frame),
        track_id=reps(batch.track_id),
        has_neighbours=torch.zeros(copies * a, dtype=torch.bool),
        neighbour_positions=empty.neighbour_positions,
        neighbour_velocities=empty.neighbour_velocities,
        neighbour_agent=empty.neighbour_agent,
        neighbour_frame=empty.neighbour_frame,
        neighbour_is_predicted=empty.neighbour_is_predicted,
        neighbour_index=empty.neighbour_index,
        neighbour_class=empty.neighbour_class,
        goals_ynet=None,
    )
