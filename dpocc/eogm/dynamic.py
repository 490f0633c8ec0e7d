"""Static / dynamic split of eOGMs by the dynamic mask (SPEC section 3, step 7; paper III-B).

``static = eOGM * (1 - M_d)`` and ``dynamic = eOGM * M_d``: a binary mask sends each cell's
masses wholly to one of the two grids, so they are disjoint and add up to the full eOGM.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

__all__ = ["split_static_dynamic"]

ArrayT = TypeVar("ArrayT", torch.Tensor, np.ndarray)


def split_static_dynamic(masses: ArrayT, mask: ArrayT) -> tuple[ArrayT, ArrayT]:
    """Split eOGMs into their static and dynamic parts.

    Args:
        masses: ``(..., 2, H, W)`` masses (torch tensor or numpy array).
        mask: ``(..., H, W)`` dynamic mask, 1 on cells of moving objects, 0 elsewhere (bool,
            integer or floating; any value is used as a weight), broadcastable to the masses'
            leading dimensions.

    Returns:
        ``(static, dynamic)``, each ``(..., 2, H, W)`` with the masses' type and dtype.

    Raises:
        ValueError: when the shapes do not fit.
    """
    if masses.ndim < 3 or masses.shape[-3] != 2:
        raise ValueError(f"masses must be (..., 2, H, W), got shape {tuple(masses.shape)}")
    if mask.ndim < 2 or tuple(mask.shape[-2:]) != tuple(masses.shape[-2:]):
        raise ValueError(
            f"mask must be (..., H, W) = (..., {masses.shape[-2]}, {masses.shape[-1]}), "
            f"got shape {tuple(mask.shape)}"
        )
    if isinstance(masses, torch.Tensor):
        m = torch.as_tensor(mask, device=masses.device).to(masses.dtype).unsqueeze(-3)
    else:
        m = np.asarray(mask).astype(masses.dtype)[..., None, :, :]
    dynamic = masses * m
    static = masses * (1 - m)
    return static, dynamic
