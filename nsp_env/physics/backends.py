"""Which back end a physics pass takes: the compiled numba kernel or the torch reference.

`WallConstraint` and `ObstacleField` carry a ``backend`` attribute (`BACKENDS`); this module
holds the one rule both follow, so that it does not import numba (`nsp_env.physics._compiled`
does, and only when the kernel is first asked for).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

#: Back ends: "numba" (one compiled pass, `nsp_env.physics._compiled`), "torch" (batched tensor
#: ops, the reference) and "auto" (numba where it is installed and applies: CPU, float32, no
#: autograd).
BACKENDS = ("auto", "numba", "torch")


def compiled_kernel(name: str) -> Callable | None:
    """The kernel ``name`` of `nsp_env.physics._compiled`, or None when numba is not installed."""
    try:
        from nsp_env.physics import _compiled
    except ImportError:
        return None
    return getattr(_compiled, name)


def takes_compiled_pass(
    backend: str, kernel: str, tensors: tuple[Tensor, ...], what: str, owner: str
) -> bool:
    """Whether a call on ``tensors`` runs the compiled ``kernel``: never with "torch"; with
    "auto" where the kernel applies (float32 CPU tensors without autograd) and numba is
    installed; with "numba" there, else a ValueError that names ``what`` and the ``owner``
    class to switch."""
    if backend == "torch":
        return False
    applies = all(
        t.device.type == "cpu" and t.dtype == torch.float32 and not t.requires_grad for t in tensors
    )
    if backend == "numba" and not applies:
        raise ValueError(
            f"the numba {what} takes float32 CPU tensors without autograd; use "
            f"{owner}.backend = 'torch' for others"
        )
    return applies and compiled_kernel(kernel) is not None
