"""Dempster-Shafer algebra on evidential occupancy masses.

Conventions (docs/decisions.md, "Mass tensors"): the frame of discernment is {O, F}. A mass tensor
has shape ``(..., 2, H, W)``; channel 0 is m(O) (occupied), channel 1 is m(F) (free), and the
remaining mass m(Θ) = 1 - m(O) - m(F) is the unknown ("occluded") mass. All masses are unitless in
[0, 1].

Every function is differentiable torch code. It also accepts numpy arrays, in which case the
result is returned as a numpy array of the input's dtype.

Total conflict
--------------
Dempster's rule divides by ``1 - K``. :func:`combine` computes that normalizer as the sum of
the non-conflicting products, ``num_O + num_F + a_Θ b_Θ``, which equals ``1 - K`` exactly but,
unlike ``1 - K``, involves no cancellation; near total conflict in float32, ``1 - K`` loses
most of its digits and the normalized masses could leave the simplex (m(O) + m(F) up to 1.03
was observed). When the normalizer falls below ``eps`` it is clamped to ``eps``. Because each
numerator is bounded by the normalizer, the result stays a valid mass; at exact total conflict
(``K = 1``, e.g. a certain "occupied" against a certain "free") both numerators are 0, so the
result is vacuous (all mass on Θ): complete disagreement is reported as complete ignorance,
never as NaN.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import numpy as np
import torch

__all__ = [
    "DEFAULT_EPS",
    "MassError",
    "combine",
    "conflict",
    "discount",
    "pignistic",
    "renormalize",
    "split_static_dynamic",
    "uncertainty",
    "vacuous",
    "validate",
]

DEFAULT_EPS = 1e-6
"""Smallest denominator ``1 - K`` used by Dempster's normalization."""


ArrayT = TypeVar("ArrayT", torch.Tensor, np.ndarray)


class MassError(ValueError):
    """Raised when a tensor is not a valid mass tensor ``(..., 2, H, W)``."""


def _to_torch(x: Any) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x
    if isinstance(x, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(x))
    if isinstance(x, int | float):
        return torch.tensor(float(x))
    raise TypeError(f"expected a torch.Tensor or numpy.ndarray, got {type(x).__name__}")


def _numpy_in_numpy_out(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Let ``fn`` take numpy arrays; return numpy when the first array argument was numpy."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        arrays = [a for a in args if isinstance(a, np.ndarray | torch.Tensor)]
        numpy_dtype = arrays[0].dtype if arrays and isinstance(arrays[0], np.ndarray) else None
        args = tuple(_to_torch(a) if isinstance(a, np.ndarray) else a for a in args)
        kwargs = {k: _to_torch(v) if isinstance(v, np.ndarray) else v for k, v in kwargs.items()}
        out = fn(*args, **kwargs)
        if numpy_dtype is None:
            return out
        if isinstance(out, tuple):
            return tuple(o.detach().cpu().numpy().astype(numpy_dtype, copy=False) for o in out)
        return out.detach().cpu().numpy().astype(numpy_dtype, copy=False)

    return wrapper


def _check_channels(m: torch.Tensor, name: str) -> None:
    if m.ndim < 3 or m.shape[-3] != 2:
        raise MassError(
            f"{name} must have shape (..., 2, H, W) with channel 0 = m(O) and channel 1 = m(F); "
            f"got shape {tuple(m.shape)}"
        )


def _split(m: torch.Tensor, name: str = "masses") -> tuple[torch.Tensor, torch.Tensor]:
    _check_channels(m, name)
    return m[..., 0, :, :], m[..., 1, :, :]


@_numpy_in_numpy_out
def conflict(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Dempster conflict ``K = a_O*b_F + a_F*b_O``.

    Args:
        a, b: masses ``(..., 2, H, W)``, broadcastable against each other.

    Returns:
        ``K`` with shape ``(..., H, W)``, in [0, 1] for valid masses.
    """
    a_o, a_f = _split(a, "a")
    b_o, b_f = _split(b, "b")
    return a_o * b_f + a_f * b_o


@_numpy_in_numpy_out
def combine(
    a: torch.Tensor,
    b: torch.Tensor,
    normalize: bool = True,
    *,
    return_conflict: bool = False,
    eps: float = DEFAULT_EPS,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """Dempster's rule of combination (paper, eq. 1; docs/decisions.md, "Dempster combination").

    ``m_O = (a_O b_O + a_O b_Θ + a_Θ b_O) / (1 - K)`` and
    ``m_F = (a_F b_F + a_F b_Θ + a_Θ b_F) / (1 - K)`` with ``K = a_O b_F + a_F b_O``.

    Args:
        a, b: masses ``(..., 2, H, W)``, broadcastable against each other.
        normalize: divide by ``1 - K`` (Dempster's rule). With ``False`` the unnormalized
            numerators are returned; :func:`renormalize` with the conflict turns them into the
            normalized result.
        return_conflict: also return ``K`` ``(..., H, W)``.
        eps: smallest denominator; see the module docstring on total conflict.

    Returns:
        The combined masses ``(..., 2, H, W)``, and ``K`` when ``return_conflict`` is set.
    """
    a_o, a_f = _split(a, "a")
    b_o, b_f = _split(b, "b")
    a_t = 1.0 - a_o - a_f
    b_t = 1.0 - b_o - b_f
    k = a_o * b_f + a_f * b_o
    num_o = a_o * b_o + a_o * b_t + a_t * b_o
    num_f = a_f * b_f + a_f * b_t + a_t * b_f
    out = torch.stack([num_o, num_f], dim=-3)
    if normalize:
        # Equal to 1 - K, computed without cancellation (module docstring, "Total conflict").
        norm = num_o + num_f + a_t * b_t
        out = out / norm.clamp_min(eps).unsqueeze(-3)
    return (out, k) if return_conflict else out


@_numpy_in_numpy_out
def renormalize(
    unnormalized: torch.Tensor, k: torch.Tensor, *, eps: float = DEFAULT_EPS
) -> torch.Tensor:
    """Divide unnormalized combined masses by ``1 - K``.

    ``renormalize(combine(a, b, normalize=False), conflict(a, b))`` equals ``combine(a, b)``
    up to rounding. The denominator is ``max(1 - K, m(O) + m(F))``: in exact arithmetic
    ``1 - K >= m(O) + m(F)`` for the numerators, so this changes nothing there, but when
    ``1 - K`` has lost digits to cancellation (near total conflict) it keeps the result inside
    the simplex.

    Args:
        unnormalized: numerators ``(..., 2, H, W)`` from ``combine(..., normalize=False)``.
        k: conflict ``(..., H, W)``.
        eps: smallest denominator, as in :func:`combine`.
    """
    _check_channels(unnormalized, "unnormalized")
    total = unnormalized[..., 0, :, :] + unnormalized[..., 1, :, :]
    denom = torch.maximum(1.0 - k, total).clamp_min(eps)
    return unnormalized / denom.unsqueeze(-3)


@_numpy_in_numpy_out
def discount(m: torch.Tensor, alpha: float | torch.Tensor) -> torch.Tensor:
    """Shafer discounting: ``m(A) -> alpha * m(A)`` for A in {O, F}; the rest goes to Θ.

    The eOGM filter ages the previous posterior with ``alpha = 0.9`` (docs/decisions.md,
    "Information aging").

    Args:
        m: masses ``(..., 2, H, W)``.
        alpha: reliability in [0, 1], a float or a tensor broadcastable to ``m``.
    """
    _check_channels(m, "masses")
    if not isinstance(alpha, torch.Tensor):
        if not 0.0 <= float(alpha) <= 1.0:
            raise ValueError(f"discount alpha must lie in [0, 1], got {alpha}")
    return m * alpha


@_numpy_in_numpy_out
def pignistic(m: torch.Tensor) -> torch.Tensor:
    """Pignistic occupancy probability ``p(O) = 0.5 m(O) + 0.5 (1 - m(F))`` (paper eq. 2).

    Args:
        m: masses ``(..., 2, H, W)``.

    Returns:
        p(O) grid ``(..., H, W)`` in [0, 1].
    """
    m_o, m_f = _split(m)
    return 0.5 * m_o + 0.5 * (1.0 - m_f)


@_numpy_in_numpy_out
def uncertainty(m: torch.Tensor) -> torch.Tensor:
    """Unknown mass ``m(Θ) = 1 - m(O) - m(F)``, shape ``(..., H, W)``."""
    m_o, m_f = _split(m)
    return 1.0 - m_o - m_f


def vacuous(
    shape: Sequence[int],
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """The vacuous mass (total ignorance, m(Θ) = 1): the identity of Dempster's rule.

    Args:
        shape: full mass shape ``(..., 2, H, W)``.
    """
    shape = tuple(int(s) for s in shape)
    if len(shape) < 3 or shape[-3] != 2:
        raise MassError(f"vacuous shape must be (..., 2, H, W), got {shape}")
    return torch.zeros(shape, dtype=dtype, device=device)


def _where(bad: torch.Tensor) -> tuple[int, ...]:
    return tuple(int(i) for i in torch.nonzero(bad, as_tuple=False)[0].tolist())


def validate(m: Any, name: str = "masses", atol: float = 1e-3) -> Any:
    """Check that ``m`` is a valid mass tensor and return it unchanged.

    Checks, in order: shape ``(..., 2, H, W)``, no NaN or infinity, no negative mass, no
    mass above 1, ``m(O) + m(F) <= 1``; each with tolerance ``atol`` (float16 storage
    rounds by up to about 5e-4).

    Raises:
        MassError: naming the failed check, the index of the first offending element and its
            value.
    """
    t = _to_torch(m).detach()
    _check_channels(t, name)
    if not (t.is_floating_point()):
        raise MassError(f"{name} must be a floating-point tensor, got dtype {t.dtype}")
    t = t.float()
    bad = ~torch.isfinite(t)
    if bad.any():
        idx = _where(bad)
        raise MassError(f"{name} contains non-finite values: {name}{list(idx)} = {t[idx].item()}")
    bad = t < -atol
    if bad.any():
        idx = _where(bad)
        raise MassError(f"{name} has a negative mass: {name}{list(idx)} = {t[idx].item():.6g}")
    bad = t > 1.0 + atol
    if bad.any():
        idx = _where(bad)
        raise MassError(f"{name} has a mass above 1: {name}{list(idx)} = {t[idx].item():.6g}")
    total = t[..., 0, :, :] + t[..., 1, :, :]
    bad = total > 1.0 + atol
    if bad.any():
        idx = _where(bad)
        where = [*idx[:-2], ":", *idx[-2:]]
        raise MassError(
            f"{name} has m(O) + m(F) > 1: {name}[{', '.join(map(str, where))}] sums to "
            f"{total[idx].item():.6g}"
        )
    return m


def split_static_dynamic(masses: ArrayT, mask: ArrayT) -> tuple[ArrayT, ArrayT]:
    """Split eOGMs into their static and dynamic parts by the dynamic mask (paper III-B).

    ``static = masses * (1 - M_d)`` and ``dynamic = masses * M_d``: a binary mask sends each
    cell's masses wholly to one of the two grids, so they are disjoint and add up to the input.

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
