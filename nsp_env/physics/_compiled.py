"""Compiled (numba) passes of the step's small-op work: the wall projection and F_env.

The torch paths (`WallConstraint.project`, `ObstacleField.repulsion` with ``backend="torch"``)
are the reference: tens of small tensor ops a call, 4-10 us each. These kernels walk the agents
once and do the same float32 arithmetic in the same order (sums from zero in the reference's
order; the norm's fused multiply-add as torch's vector_norm), so they agree with the reference
to float32 rounding (bit for bit on the hosts measured); tests compare both. Imported only when
numba is installed.
"""

from __future__ import annotations

import numba
import numpy as np

_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_HALF = np.float32(0.5)
_EPS = np.float32(1e-6)


@numba.njit(cache=True, nogil=True)
def project_kernel(
    table: np.ndarray,
    width: int,
    height: int,
    position: np.ndarray,
    velocity: np.ndarray,
    radius: np.ndarray,
    reach: np.ndarray,
    alive: np.ndarray,
    passes: int,
) -> bool:
    """Project the discs ``[A, 2]`` in place; True if any moved.

    ``table`` is the ``[H W, 3]`` (signed distance, normal x, normal y) table, ``radius`` and
    ``reach`` (radius + 1.5, the pre-filter's bound) ``[A]`` float32, ``alive`` ``[A]`` bool.
    """
    moved = False
    for a in range(position.shape[0]):
        if not alive[a]:
            continue
        px, py = position[a, 0], position[a, 1]
        # Pre-filter: the signed distance at the pixel under the centre (clamped to the map).
        c = int(np.floor(px)) if np.isfinite(px) else 0
        r = int(np.floor(py)) if np.isfinite(py) else 0
        c = min(max(c, 0), width - 1)
        r = min(max(r, 0), height - 1)
        if not table[r * width + c, 0] < reach[a]:
            continue
        vx, vy = velocity[a, 0], velocity[a, 1]
        rad = radius[a]
        for _ in range(passes):
            fcol, frow = np.floor(px), np.floor(py)
            inside = fcol >= 0 and fcol < width and frow >= 0 and frow < height
            x = min(max(px, _F0), np.float32(width)) - _HALF
            y = min(max(py, _F0), np.float32(height)) - _HALF
            c0, r0 = np.floor(x), np.floor(y)
            fx, fy = x - c0, y - r0
            r_lo = min(max(int(r0), 0), height - 1)
            r_hi = min(max(int(r0) + 1, 0), height - 1)
            c_lo = min(max(int(c0), 0), width - 1)
            c_hi = min(max(int(c0) + 1, 0), width - 1)
            sdf, n0, n1 = _F0, _F0, _F0
            for i in range(2):
                wy = _F1 - fy if i == 0 else fy
                row = r_lo if i == 0 else r_hi
                for j in range(2):
                    wx = _F1 - fx if j == 0 else fx
                    k = row * width + (c_lo if j == 0 else c_hi)
                    w = wy * wx
                    sdf += w * table[k, 0]
                    n0 += w * table[k, 1]
                    n1 += w * table[k, 2]
            # torch.linalg.vector_norm of two float32s is sqrt(fma(y, y, x * x)); the fma is
            # exact in float64 (a 48-bit product plus a float32), then rounded once.
            norm = np.sqrt(np.float32(np.float64(n1) * np.float64(n1) + np.float64(n0 * n0)))
            if norm > _EPS:
                n0, n1 = n0 / norm, n1 / norm
            else:
                n0, n1 = _F0, _F0
            depth = max(rad - sdf, _F0)
            if not (depth > _F0 and inside):
                break  # this disc is clear: a further pass would not move it either
            moved = True
            px += n0 * depth
            py += n1 * depth
            inward = min(vx * n0 + vy * n1, _F0)
            vx -= inward * n0
            vy -= inward * n1
        position[a, 0], position[a, 1] = px, py
        velocity[a, 0], velocity[a, 1] = vx, vy
    return moved


@numba.njit(cache=True, nogil=True)
def environment_kernel(
    tables: np.ndarray,
    stride: int,
    limit_col: np.float32,
    limit_row: np.float32,
    position: np.ndarray,
    velocity: np.ndarray,
    side: np.float32,
    half: np.float32,
    weights: np.ndarray,
    min_distance_sq: np.float32,
    force: np.ndarray,
) -> None:
    """F_env / k_env ``[A, 2]`` into ``force`` (`ObstacleField.repulsion`'s arithmetic).

    ``tables`` are the ``[(H + 1)(W + 1), 3 C]`` int64 summed-area tables, ``weights`` the
    ``[C]`` float32 class weights; view boxes as `ObstacleField.view_box`.
    """
    n_classes = weights.shape[0]
    for a in range(position.shape[0]):
        px, py = position[a, 0], position[a, 1]
        box = np.zeros(4, dtype=np.int64)  # lo col, lo row, hi col, hi row
        for d in range(2):
            p, v = (px, velocity[a, 0]) if d == 0 else (py, velocity[a, 1])
            limit = limit_col if d == 0 else limit_row
            shift = side if v < 0 else (half if v == 0 else _F0)
            start = np.floor(p) - shift
            box[d] = int(min(max(start, _F0), limit))
            box[2 + d] = int(min(max(start + side, _F0), limit))
        hi_hi = box[3] * stride + box[2]
        hi_lo = box[3] * stride + box[0]
        lo_hi = box[1] * stride + box[2]
        lo_lo = box[1] * stride + box[0]
        fx, fy = _F0, _F0
        for c in range(n_classes):
            s = np.empty(3, dtype=np.float32)
            for q in range(3):
                j = 3 * c + q
                s[q] = np.float32(
                    tables[hi_hi, j] - tables[hi_lo, j] - tables[lo_hi, j] + tables[lo_lo, j]
                )
            count = s[0]
            dx = px - (s[1] / max(count, _F1) + _HALF)
            dy = py - (s[2] / max(count, _F1) + _HALF)
            dist_sq = max(dx * dx + dy * dy, min_distance_sq)
            scale = weights[c] / dist_sq if count > _F0 else _F0
            fx += dx * scale
            fy += dy * scale
        force[a, 0], force[a, 1] = fx, fy
