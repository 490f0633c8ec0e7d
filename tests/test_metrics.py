"""Tests of dpocc.metrics against independent slow implementations.

The image-similarity reference below follows the definition cell by cell: discretize with
float64 comparisons, then for every class cell of one grid take the brute-force minimum of
|di| + |dj| over the class cells of the other grid.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dpocc import metrics as M

# ---------------------------------------------------------------------------- references


def discretize_ref(p: np.ndarray, occupied: float = 0.85, free: float = 0.20) -> np.ndarray:
    """0 occupied, 1 occluded, 2 free (the order of the IS terms)."""
    p = np.asarray(p, dtype=np.float64)
    return np.where(p >= occupied, 0, np.where(p >= free, 1, 2))


def _mean_nearest(cells_a: np.ndarray, cells_b: np.ndarray) -> float:
    """Mean over cells_a of the L1 distance to the nearest of cells_b, in slabs of rows."""
    best = np.empty(len(cells_a), dtype=np.int64)
    for s in range(0, len(cells_a), 2048):
        diff = np.abs(cells_a[s : s + 2048, None, :] - cells_b[None, :, :]).sum(-1)
        best[s : s + 2048] = diff.min(axis=1)
    return float(best.mean())


def is_terms_ref(t: np.ndarray, p: np.ndarray, occupied=0.85, free=0.20) -> np.ndarray:
    """Per-class terms d(t, p) + d(p, t) of one pair of (H, W) grids, by definition."""
    h, w = t.shape
    a, b = discretize_ref(t, occupied, free), discretize_ref(p, occupied, free)
    terms = np.zeros(3)
    for c in range(3):
        for x, y in ((a, b), (b, a)):
            cx, cy = np.argwhere(x == c), np.argwhere(y == c)
            terms[c] += (h + w) if len(cx) == 0 or len(cy) == 0 else _mean_nearest(cx, cy)
    return terms


def is_ref(t: np.ndarray, p: np.ndarray, **kw) -> tuple[np.ndarray, np.ndarray]:
    """IS and terms over leading dims, looping over frames."""
    t, p = np.asarray(t), np.asarray(p)
    lead = t.shape[:-2]
    flat_t = t.reshape(-1, *t.shape[-2:])
    flat_p = p.reshape(-1, *p.shape[-2:])
    terms = np.stack([is_terms_ref(a, b, **kw) for a, b in zip(flat_t, flat_p, strict=True)])
    terms = terms.reshape(*lead, 3)
    return terms.sum(-1), terms


# --------------------------------------------------------------------------- grid makers

_EDGE_VALUES = np.array(
    [
        0.0,
        1.0,
        0.5,
        0.85,
        0.2,
        np.nextafter(np.float32(0.85), np.float32(0)),
        np.nextafter(np.float32(0.2), np.float32(0)),
        np.nextafter(np.float32(0.85), np.float32(1)),
    ],
    dtype=np.float32,
)


def random_grids(rng: np.random.Generator, shape, edge_fraction=0.2) -> torch.Tensor:
    """float32 p(O) in [0, 1] with some values exactly at or one ulp around the thresholds."""
    x = rng.random(shape, dtype=np.float32)
    edge = rng.random(shape) < edge_fraction
    x[edge] = rng.choice(_EDGE_VALUES, size=int(edge.sum()))
    return torch.from_numpy(x)


def blob_grids(rng: np.random.Generator, n: int, h: int, w: int) -> torch.Tensor:
    """Structured maps: smooth blobs of each class, as real OGMs have."""
    coarse = torch.from_numpy(rng.random((n, 1, max(2, h // 5), max(2, w // 5)))).float()
    smooth = torch.nn.functional.interpolate(coarse, size=(h, w), mode="bilinear")[:, 0]
    out = torch.full((n, h, w), 0.05)
    out[smooth > 0.45] = 0.5
    out[smooth > 0.7] = 0.95
    return out


def assert_is_matches(t: torch.Tensor, p: torch.Tensor, **kw) -> None:
    value, terms = M.image_similarity(t, p, return_terms=True, **kw)
    kw.pop("chunk", None)
    ref_value, ref_terms = is_ref(t.double().numpy(), p.double().numpy(), **kw)
    assert value.dtype == torch.float64 and value.shape == t.shape[:-2]
    assert terms.shape == (*t.shape[:-2], 3)
    np.testing.assert_allclose(terms.numpy(), ref_terms, rtol=0, atol=1e-9)
    np.testing.assert_allclose(value.numpy(), ref_value, rtol=0, atol=1e-9)


# ------------------------------------------------------------------- image similarity


@pytest.mark.parametrize("seed", range(6))
def test_is_matches_definition_on_random_grids(seed):
    rng = np.random.default_rng(seed)
    h, w = (int(v) for v in rng.integers(1, 19, size=2))
    b, t = (int(v) for v in rng.integers(1, 4, size=2))
    target = random_grids(rng, (b, t, h, w))
    pred = random_grids(rng, (b, t, h, w))
    assert_is_matches(target, pred)


def test_is_matches_definition_on_structured_grids():
    rng = np.random.default_rng(10)
    target = blob_grids(rng, 6, 40, 52).view(2, 3, 40, 52)
    pred = torch.roll(target, shifts=(2, -3), dims=(-2, -1)).clone()
    pred[..., :5, :] = 0.5
    assert_is_matches(target, pred)


def test_is_sparse_classes_and_long_distances():
    rng = np.random.default_rng(11)
    h, w = 23, 31
    target = torch.full((4, h, w), 0.05)
    pred = torch.full((4, h, w), 0.05)
    for k in range(4):  # a couple of far-apart occupied and occluded cells
        for grid in (target, pred):
            i, j = rng.integers(0, h, 2), rng.integers(0, w, 2)
            grid[k, i[0], j[0]] = 0.9
            grid[k, i[1], j[1]] = 0.3
    assert_is_matches(target, pred)


def test_is_identical_grids():
    rng = np.random.default_rng(12)
    h, w = 9, 14
    grid = random_grids(rng, (h, w), edge_fraction=0.0)
    grid[0, 0], grid[0, 1], grid[0, 2] = 0.9, 0.5, 0.1  # all three classes present
    value, terms = M.image_similarity(grid, grid, return_terms=True)
    assert value.shape == () and value.item() == 0.0
    assert torch.equal(terms, torch.zeros(3, dtype=torch.float64))
    # Without occluded cells, two identical grids score 2 (H + W) on that class.
    two = torch.where(grid >= 0.5, 0.95, 0.05)
    value, terms = M.image_similarity(two, two, return_terms=True)
    assert terms.tolist() == [0.0, 2.0 * (h + w), 0.0]
    assert value.item() == 2.0 * (h + w)


def test_is_hand_case_single_cells():
    # 3 x 4: target occupied at (0, 0), prediction occupied at (2, 3), the rest free.
    t = torch.full((3, 4), 0.1)
    p = torch.full((3, 4), 0.1)
    t[0, 0] = 0.9
    p[2, 3] = 0.9
    value, terms = M.image_similarity(t, p, return_terms=True)
    # occupied: 5 + 5; occluded absent in both: 2 (3 + 4); free: the one free cell of each grid
    # that is occupied in the other is 1 away from the nearest free cell: 1/11 each way.
    assert terms[0].item() == 10.0
    assert terms[1].item() == 14.0
    assert terms[2].item() == pytest.approx(2.0 / 11.0, abs=1e-15)
    assert value.item() == pytest.approx(24.0 + 2.0 / 11.0, abs=1e-13)


def test_is_class_absent_in_one_or_both_grids():
    h, w = 64, 64  # big enough that the discarded integer sums overflow int16
    free = torch.zeros(2, h, w)
    occupied = torch.ones(2, h, w)
    value, terms = M.image_similarity(free, occupied, return_terms=True)
    # occupied: absent in target; occluded: absent in both; free: absent in prediction
    assert torch.equal(terms, torch.full((2, 3), 2.0 * (h + w), dtype=torch.float64))
    assert value.tolist() == [6.0 * (h + w)] * 2
    half = torch.zeros(1, 40, 40)  # 40 x 40 still overflows the discarded int16 sums
    half[:, :, :20] = 0.5
    assert_is_matches(half, torch.ones(1, 40, 40))
    assert_is_matches(half, torch.zeros(1, 40, 40))


def test_is_one_by_one_and_thin_grids():
    rng = np.random.default_rng(13)
    for h, w in [(1, 1), (1, 9), (7, 1), (2, 2)]:
        assert_is_matches(random_grids(rng, (5, h, w)), random_grids(rng, (5, h, w)))


def test_is_threshold_edges_follow_exact_comparisons():
    below_occ = float(np.nextafter(np.float32(0.85), np.float32(0)))
    below_free = float(np.nextafter(np.float32(0.2), np.float32(0)))
    t = torch.tensor([[0.85, below_occ, 0.2, below_free]])
    # 0.85 -> occupied, just below -> occluded, 0.2 -> occluded, just below -> free
    p = torch.tensor([[0.9, 0.5, 0.5, 0.1]])
    value, terms = M.image_similarity(t, p, return_terms=True)
    assert value.item() == 0.0 and terms.tolist() == [0.0, 0.0, 0.0]
    for dtype in (torch.float64, torch.float16, torch.bfloat16):
        tt, pp = t.to(dtype), p.to(dtype)
        expected = is_ref(tt.double().numpy(), pp.double().numpy())[0]
        assert M.image_similarity(tt, pp).item() == pytest.approx(float(expected), abs=1e-12)
    # -0.0 is a valid p(O): below every positive threshold, and >= a threshold of 0.
    z = torch.tensor([[-0.0, 0.0, 0.3, 1.0]])
    for kw in ({}, {"free": 0.0}, {"free": 0.0, "occupied": 0.0}):
        assert_is_matches(z, torch.tensor([[0.0, -0.0, 0.9, 0.1]]), **kw)


def test_is_custom_thresholds():
    rng = np.random.default_rng(14)
    t, p = random_grids(rng, (3, 8, 11)), random_grids(rng, (3, 8, 11))
    assert_is_matches(t, p, occupied=0.6, free=0.4)
    assert_is_matches(t, p, occupied=0.5, free=0.5)  # no occluded class
    assert_is_matches(t, p, occupied=1.0, free=0.0)


def test_is_errors_name_the_global_index_whatever_the_chunk():
    t = torch.rand(4, 3, 5, 6)
    bad = t.clone()
    bad[3, 1, 4, 2] = 1.5
    for chunk in (1, 5, None):
        with pytest.raises(ValueError, match=r"pred\[3, 1, 4, 2\] = 1\.5"):
            M.image_similarity(t, bad, chunk=chunk)


def test_is_mixed_input_dtypes():
    rng = np.random.default_rng(18)
    t = random_grids(rng, (3, 9, 8))
    p = random_grids(rng, (3, 9, 8)).double()
    assert_is_matches(t, p)


def test_is_chunking_does_not_change_results():
    rng = np.random.default_rng(15)
    t, p = random_grids(rng, (2, 7, 12, 10)), random_grids(rng, (2, 7, 12, 10))
    full = M.image_similarity(t, p)
    for chunk in (1, 3, 5, 14, 100):
        assert torch.equal(M.image_similarity(t, p, chunk=chunk), full)


def test_is_int32_path_for_long_grids():
    # H + W large enough that the scans need int32 (int16 would overflow).
    rng = np.random.default_rng(16)
    h, w = 1, 4200
    t = torch.full((1, h, w), 0.05)
    p = torch.full((1, h, w), 0.05)
    t[..., 2100:] = 0.5
    p[..., 1500:3900] = 0.5
    t[0, 0, rng.integers(0, w, 3)] = 0.9
    p[0, 0, rng.integers(0, w, 2)] = 0.9
    assert_is_matches(t, p)


def test_is_shapes_and_empty_batch():
    x = torch.rand(0, 3, 5, 6)
    value, terms = M.image_similarity(x, x, return_terms=True)
    assert value.shape == (0, 3) and terms.shape == (0, 3, 3)
    y = torch.rand(4, 5)
    assert M.image_similarity(y, y).shape == ()


def test_is_ignores_autograd():
    t = torch.rand(2, 6, 6, requires_grad=True)
    out = M.image_similarity(t, torch.rand(2, 6, 6))
    assert not out.requires_grad


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_is_same_on_cuda():
    rng = np.random.default_rng(17)
    t, p = random_grids(rng, (3, 5, 32, 40)), random_grids(rng, (3, 5, 32, 40))
    cpu_value, cpu_terms = M.image_similarity(t, p, return_terms=True)
    gpu_value, gpu_terms = M.image_similarity(t.cuda(), p.cuda(), return_terms=True)
    assert torch.equal(gpu_terms.cpu(), cpu_terms) and torch.equal(gpu_value.cpu(), cpu_value)


# ---------------------------------------------------------------------- squared errors


def test_mse_hand_case():
    t = torch.tensor([[1.0, 0.0], [0.5, 0.5]])
    p = torch.tensor([[0.0, 0.0], [0.5, 1.0]])
    on = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    off = 1.0 - on
    assert M.occupancy_mse(t, p).item() == 0.3125
    assert M.dynamic_mse(t, p, on).item() == 0.3125
    assert M.dynamic_cell_mse(t, p, on).item() == 0.625
    assert M.dynamic_mse(t, p, off).item() == 0.0
    assert M.dynamic_cell_mse(t, p, off).item() == 0.0
    assert math.isnan(M.dynamic_cell_mse(t, p, torch.zeros(2, 2)).item())


@pytest.mark.parametrize("mask_dtype", [torch.bool, torch.float32, torch.uint8, torch.int64])
def test_mse_functions_match_numpy(mask_dtype):
    rng = np.random.default_rng(20)
    t = rng.random((3, 4, 9, 7))
    p = rng.random((3, 4, 9, 7))
    m = rng.random((3, 4, 9, 7)) < 0.3
    m[1, 2] = False  # one empty mask
    tt, pp = torch.from_numpy(t), torch.from_numpy(p)
    mm = torch.from_numpy(m).to(mask_dtype)
    np.testing.assert_allclose(
        M.occupancy_mse(tt, pp).numpy(), ((t - p) ** 2).mean((-2, -1)), rtol=1e-12
    )
    np.testing.assert_allclose(
        M.dynamic_mse(tt, pp, mm).numpy(), ((t * m - p * m) ** 2).mean((-2, -1)), rtol=1e-12
    )
    with np.errstate(invalid="ignore"):
        cell = (((t - p) ** 2) * m).sum((-2, -1)) / m.sum((-2, -1))
    out = M.dynamic_cell_mse(tt, pp, mm).numpy()
    assert np.isnan(out[1, 2]) and np.isnan(cell[1, 2])
    np.testing.assert_allclose(out, cell, rtol=1e-12)
    # float32 inputs: same values up to float32 rounding of the differences
    f32 = M.occupancy_mse(tt.float(), pp.float()).numpy()
    np.testing.assert_allclose(f32, ((t - p) ** 2).mean((-2, -1)), rtol=1e-6)


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "fn",
    [
        M.occupancy_mse,
        M.image_similarity,
        lambda t, p: M.dynamic_mse(t, p, torch.ones(tuple(t.shape))),
        lambda t, p: M.dynamic_cell_mse(t, p, torch.ones(tuple(t.shape))),
    ],
)
def test_functional_input_errors(fn):
    good = torch.rand(2, 4, 5)
    with pytest.raises(ValueError, match=r"target must have at least 2 dims .*got shape \(5,\)"):
        fn(torch.rand(5), torch.rand(5))
    with pytest.raises(ValueError, match=r"pred must have the shape of target \(2, 4, 5\), got "):
        fn(good, torch.rand(2, 4, 6))
    bad = good.clone()
    bad[1, 2, 3] = float("nan")
    with pytest.raises(ValueError, match=r"pred must be finite, got pred\[1, 2, 3\] = nan"):
        fn(good, bad)
    bad[1, 2, 3] = float("inf")
    with pytest.raises(ValueError, match=r"target must be finite, got target\[1, 2, 3\] = inf"):
        fn(bad, good)
    bad[1, 2, 3] = 1.25
    with pytest.raises(ValueError, match=r"in \[0, 1\], got target\[1, 2, 3\] = 1\.25"):
        fn(bad, good)
    bad[1, 2, 3] = -0.5
    with pytest.raises(ValueError, match=r"in \[0, 1\], got pred\[1, 2, 3\] = -0\.5"):
        fn(good, bad)
    with pytest.raises(ValueError, match=r"floating-point.*torch\.int64"):
        fn(torch.zeros(2, 4, 5, dtype=torch.int64), good)
    with pytest.raises(TypeError, match=r"target must be a torch\.Tensor"):
        fn(good.numpy(), good)


def test_mask_errors():
    t = torch.rand(2, 3, 3)
    with pytest.raises(
        ValueError, match=r"mask must be binary \(0 or 1\), got mask\[1, 0, 2\] = 0.5"
    ):
        m = torch.zeros(2, 3, 3)
        m[1, 0, 2] = 0.5
        M.dynamic_mse(t, t, m)
    with pytest.raises(ValueError, match=r"mask must have the shape of target \(2, 3, 3\)"):
        M.dynamic_cell_mse(t, t, torch.zeros(2, 3, 4))


def test_image_similarity_argument_errors():
    t = torch.rand(3, 3)
    with pytest.raises(ValueError, match=r"free must not exceed occupied, got free=0\.9"):
        M.image_similarity(t, t, occupied=0.5, free=0.9)
    with pytest.raises(ValueError, match=r"occupied must lie in \[0, 1\], got 1.5"):
        M.image_similarity(t, t, occupied=1.5)
    with pytest.raises(ValueError, match="free must be a number"):
        M.image_similarity(t, t, free="0.2")
    with pytest.raises(ValueError, match="chunk must be a positive int or None, got 0"):
        M.image_similarity(t, t, chunk=0)


# ------------------------------------------------------------------------- metric classes


def _numpy_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """Expected compute() of per-frame values (B, T), NaN entries left out."""
    per_step, per_step_se, count = [], [], []
    for col in values.T:
        col = col[~np.isnan(col)]
        count.append(len(col))
        per_step.append(col.mean() if len(col) else np.nan)
        per_step_se.append(col.std(ddof=1) / np.sqrt(len(col)) if len(col) > 1 else np.nan)
    per_step = np.array(per_step)
    defined = per_step[~np.isnan(per_step)]
    return {
        "per_step": per_step,
        "per_step_se": np.array(per_step_se),
        "mean": defined.mean(),
        "se": defined.std(ddof=1) / np.sqrt(len(defined)),
        "count": np.array(count),
    }


def _assert_stats(res: dict[str, torch.Tensor], expected: dict[str, np.ndarray]) -> None:
    assert set(res) == {"per_step", "per_step_se", "mean", "se", "count", "window_se"}
    for key, want in expected.items():
        got = res[key].numpy()
        if key == "count":
            assert res[key].dtype == torch.int64
            np.testing.assert_array_equal(got, want)
        else:
            assert res[key].dtype == torch.float64
            np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-15, equal_nan=True)


def test_occupancy_mse_metric_on_hand_built_batch():
    # target 0, prediction constant c[b, t] over the grid: per-frame MSE = c^2 exactly.
    c = np.array([[0.1, 0.2, 0.3], [0.3, 0.1, 0.5], [0.2, 0.6, 0.4], [0.0, 0.25, 0.5]])
    b, t = c.shape
    pred = torch.from_numpy(c).view(b, t, 1, 1).expand(b, t, 4, 5).contiguous()
    metric = M.OccupancyMSE(horizon=t)
    metric.update(torch.zeros_like(pred), pred)
    _assert_stats(metric.compute(), _numpy_stats(c**2))


def test_accumulating_updates_equals_one_update_and_reset():
    rng = np.random.default_rng(30)
    t = torch.from_numpy(rng.random((7, 3, 6, 6)))
    p = torch.from_numpy(rng.random((7, 3, 6, 6)))
    mask = torch.from_numpy(rng.random((7, 3, 6, 6)) < 0.2)
    for cls, with_mask in [
        (M.OccupancyMSE, False),
        (M.DynamicMSE, True),
        (M.DynamicCellMSE, True),
        (M.ImageSimilarity, False),
    ]:
        extra = (mask,) if with_mask else ()
        one = cls(horizon=3)
        one.update(t, p, *extra)
        parts = cls(horizon=3)
        for s in (slice(0, 2), slice(2, 3), slice(3, 7)):
            parts.update(t[s], p[s], *(e[s] for e in extra))
        a, b = one.compute(), parts.compute()
        for key in a:
            torch.testing.assert_close(a[key], b[key], rtol=1e-12, atol=1e-15, equal_nan=True)
        # merging states, as DDP's sum reduction does, gives the same result
        left, right = cls(horizon=3), cls(horizon=3)
        left.update(t[:4], p[:4], *(e[:4] for e in extra))
        right.update(t[4:], p[4:], *(e[4:] for e in extra))
        left.merge_state(right)
        for key, value in left.compute().items():
            torch.testing.assert_close(value, a[key], rtol=1e-12, atol=1e-15, equal_nan=True)
        assert all(fx is torch.sum or fx == "sum" or getattr(fx, "__name__", "") == "dim_zero_sum"
                   for fx in one._reductions.values())  # fmt: skip
        one.reset()
        assert torch.equal(one.count, torch.zeros(3, dtype=torch.int64))
        assert one.total.dtype == torch.float64 and torch.all(one.total == 0)
        one.update(t, p, *extra)
        for key, value in one.compute().items():
            torch.testing.assert_close(value, a[key], rtol=0, atol=0, equal_nan=True)


def test_metric_classes_match_functional_values():
    rng = np.random.default_rng(31)
    t = blob_grids(rng, 8, 20, 24).view(4, 2, 20, 24)
    p = torch.roll(t, 1, dims=-1).clone()
    p[0, 1] = 0.5
    mask = t > 0.9
    for metric, values in [
        (M.OccupancyMSE(2), M.occupancy_mse(t, p)),
        (M.DynamicMSE(2), M.dynamic_mse(t, p, mask)),
        (M.DynamicCellMSE(2), M.dynamic_cell_mse(t, p, mask)),
        (M.ImageSimilarity(2), M.image_similarity(t, p)),
    ]:
        metric.update(t, p, mask) if metric.needs_mask else metric.update(t, p)
        _assert_stats(metric.compute(), _numpy_stats(values.numpy()))


def test_dynamic_cell_mse_skips_empty_masks():
    rng = np.random.default_rng(32)
    t = torch.from_numpy(rng.random((3, 4, 5, 5)))
    p = torch.from_numpy(rng.random((3, 4, 5, 5)))
    mask = torch.from_numpy(rng.random((3, 4, 5, 5)) < 0.5)
    mask[:, 2] = False  # step 2: no dynamic cell in any sample
    mask[0, 0] = False  # step 0: one sample left out
    metric = M.DynamicCellMSE(horizon=4)
    metric.update(t, p, mask)
    res = metric.compute()
    assert res["count"].tolist() == [2, 3, 0, 3]
    assert math.isnan(res["per_step"][2]) and math.isnan(res["per_step_se"][2])
    _assert_stats(res, _numpy_stats(M.dynamic_cell_mse(t, p, mask).numpy()))


def test_single_sample_and_no_sample():
    metric = M.OccupancyMSE(horizon=2)
    metric.update(torch.zeros(1, 2, 3, 3), torch.full((1, 2, 3, 3), 0.5))
    res = metric.compute()
    assert res["per_step"].tolist() == [0.25, 0.25]
    assert all(math.isnan(v) for v in res["per_step_se"].tolist())
    assert res["mean"].item() == 0.25 and res["se"].item() == 0.0
    empty = M.DynamicCellMSE(horizon=1)
    empty.update(torch.zeros(2, 1, 3, 3), torch.zeros(2, 1, 3, 3), torch.zeros(2, 1, 3, 3))
    res = empty.compute()
    assert res["count"].tolist() == [0]
    assert math.isnan(res["mean"].item()) and math.isnan(res["se"].item())


def test_metric_update_errors():
    metric = M.OccupancyMSE(horizon=3)
    x = torch.rand(2, 3, 4, 4)
    with pytest.raises(ValueError, match=r"target must be \(B, T, H, W\), got shape \(3, 4, 4\)"):
        metric.update(x[0], x[0])
    with pytest.raises(ValueError, match=r"expected T = horizon = 3 steps, got T = 2"):
        metric.update(x[:, :2], x[:, :2])
    with pytest.raises(ValueError, match="takes no mask"):
        metric.update(x, x, x > 0.5)
    with pytest.raises(ValueError, match="needs the dynamic mask"):
        M.DynamicMSE(horizon=3).update(x, x)
    with pytest.raises(ValueError, match="mask must be binary"):
        M.DynamicMSE(horizon=3).update(x, x, x)
    with pytest.raises(ValueError, match=r"pred must hold probabilities in \[0, 1\]"):
        metric.update(x, x + 1.0)
    bad = x.clone()
    bad[1, 2, 0, 3] = float("nan")
    with pytest.raises(ValueError, match=r"target must be finite, got target\[1, 2, 0, 3\] = nan"):
        M.ImageSimilarity(3, chunk=1).update(bad, x)
    with pytest.raises(ValueError, match=r"T = horizon = 3 steps, got T = 2"):
        M.ImageSimilarity(3).update(x[:, :2], x[:, :2])
    for bad in (0, -1, 2.5, True, "3"):
        with pytest.raises(ValueError, match="horizon must be a positive int"):
            M.OccupancyMSE(horizon=bad)
    with pytest.raises(ValueError, match="free must not exceed occupied"):
        M.ImageSimilarity(3, occupied=0.1, free=0.2)


def test_window_se_is_the_sampling_error_of_the_windows_mean_over_steps():
    """Hand case: three 1-cell windows of three steps, target 0, so each step's MSE is pred**2;
    the windows' means are 0.14/3, 0.04 and 0.25/3."""
    from dpocc.metrics import DynamicCellMSE, OccupancyMSE

    pred = torch.tensor([[0.1, 0.2, 0.3], [0.2, 0.2, 0.2], [0.5, 0.0, 0.0]], dtype=torch.float64)
    pred = pred[:, :, None, None]
    target = torch.zeros_like(pred)
    windows = np.array([0.14 / 3, 0.04, 0.25 / 3])
    expected = windows.std(ddof=1) / np.sqrt(3)
    metric = OccupancyMSE(3)
    metric.update(target[:2], pred[:2])  # in two batches: the same sums
    metric.update(target[2:], pred[2:])
    res = metric.compute()
    assert float(res["window_se"]) == pytest.approx(expected, rel=1e-12)
    assert float(res["mean"]) == pytest.approx(windows.mean(), rel=1e-12)
    # a step without dynamic cells leaves the window's mean over the other steps
    mask = torch.ones_like(pred)
    mask[1, 0] = 0  # window 1, step 0: empty mask, NaN for the per-cell dynamic MSE
    cells = DynamicCellMSE(3)
    cells.update(target, pred, mask)
    means = np.array([0.14 / 3, 0.04, 0.25 / 3])  # window 1 averages its two other steps: 0.04
    assert float(cells.compute()["window_se"]) == pytest.approx(means.std(ddof=1) / np.sqrt(3))


# ------------------------------------------------------- thread counts (dpocc.threads)


@pytest.fixture
def two_threads():
    """torch at 2 threads, fresh metric tuners, the auto policy; all restored after."""
    from dpocc import threads as T

    n, policy = torch.get_num_threads(), T.work_thread_policy()
    T.reset_work_tuners()
    T.set_work_thread_policy("auto")
    torch.set_num_threads(2)
    yield T
    T.reset_work_tuners()
    T.set_work_thread_policy(policy)
    torch.set_num_threads(n)


def _all_metric_values(t, p, m):
    metric_set = M.metric_set(t.shape[1]) if t.ndim == 4 else None
    out = [
        M.occupancy_mse(t, p),
        M.dynamic_mse(t, p, m),
        M.dynamic_cell_mse(t, p, m),
        *M.image_similarity(t, p, return_terms=True),
    ]
    if metric_set is not None:
        M.score_batch(torch.stack([t, 1 - t], 2), m, torch.stack([p, 1 - p], 2), metric_set)
        out += [torch.tensor(r["per_step"]) for r in M.metric_results(metric_set).values()]
    return out


@pytest.mark.parametrize("shape", [(1, 512, 512), (2, 3, 64, 48), (1, 2, 300, 301)])
def test_metric_results_do_not_depend_on_the_thread_count(two_threads, shape):
    # A single large float32 grid used to be summed over (H, W) at once, which splits its
    # cells among the threads: its MSE differed in the last bit between 1 and 2 threads.
    g = torch.Generator().manual_seed(0)  # seed 0: the (1, 512, 512) case failed before
    t, p = torch.rand(shape, generator=g), torch.rand(shape, generator=g)
    m = torch.rand(shape, generator=g) < 0.3
    runs = {}
    for policy, n in (("inherit", 1), ("inherit", 2), ("auto", 2)):
        two_threads.set_work_thread_policy(policy)
        torch.set_num_threads(n)
        runs[policy, n] = [_all_metric_values(t, p, m) for _ in range(3)]  # auto: trials too
    ref = runs["inherit", 1][0]
    for values in runs.values():
        for call in values:
            for a, b in zip(ref, call, strict=True):
                assert torch.equal(a, b) or (torch.isnan(a) == torch.isnan(b)).all()
                assert torch.equal(torch.nan_to_num(a), torch.nan_to_num(b))


def test_metric_calls_restore_the_thread_count(two_threads):
    t, p, m = torch.rand(4, 3, 32, 32), torch.rand(4, 3, 32, 32), torch.rand(4, 3, 32, 32) < 0.5
    for _ in range(6):  # through a tuner trial: some calls run at 1 thread inside
        _all_metric_values(t, p, m)
        assert torch.get_num_threads() == 2
    bad = p.clone()
    bad[3, 2, 5, 7] = float("nan")
    with pytest.raises(ValueError, match="finite"):
        M.image_similarity(t, bad, chunk=1)  # raises inside a timed chunk
    assert torch.get_num_threads() == 2
    kinds = {kind for kind, _ in two_threads._work_tuners}
    assert {"mse", "dynamic_mse", "dynamic_cell_mse", "image_similarity", "pignistic"} <= kinds


def test_image_similarity_times_each_chunk_and_never_exceeds_the_callers_count(
    two_threads, monkeypatch
):
    t, p = torch.rand(7, 16, 16), torch.rand(7, 16, 16)
    M.image_similarity(t, p, chunk=2)  # 4 chunks: 2, 2, 2, 1 pairs
    tuner = two_threads._work_tuners["image_similarity", 2]
    assert tuner.candidates == [1, 2] and tuner._step == 4
    # one thread set by the caller (threads=1): the metrics keep it, nothing is tuned
    seen = []
    real = M._ISWorkspace.run
    monkeypatch.setattr(
        M._ISWorkspace,
        "run",
        lambda self, *a: seen.append(torch.get_num_threads()) or real(self, *a),
    )
    torch.set_num_threads(1)
    two_threads.reset_work_tuners()
    M.image_similarity(t, p, chunk=2)
    assert seen == [1, 1, 1, 1] and not two_threads._work_tuners
    assert torch.get_num_threads() == 1


# ------------------------------------------------- occupancy as a classification (issue 23)


def _exact_ap_auc(p: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """Exact AP (step-wise, at every distinct score) and ROC AUC (Mann-Whitney, ties 1/2)."""
    order = np.argsort(-p, kind="stable")
    p, t = p[order], t[order]
    last = np.r_[p[1:] != p[:-1], True]  # the end of each run of tied scores
    tp = np.cumsum(t)[last]
    fp = np.cumsum(1 - t)[last]
    precision, recall = tp / (tp + fp), tp / t.sum()
    ap = float(np.sum(np.diff(np.r_[0.0, recall]) * precision))
    pos, neg = p[t == 1], p[t == 0]
    greater = (pos[:, None] > neg[None, :]).sum() + 0.5 * (pos[:, None] == neg[None, :]).sum()
    return ap, float(greater / (len(pos) * len(neg)))


def test_occupancy_scores_hand_case():
    # occupied (p >= 0.85): the 0.9 and 0.95 cells; predicted 0.8 and 0.3 there, 0.4 and 0.2
    # elsewhere. Ranked 0.8 (+), 0.4 (-), 0.3 (+), 0.2 (-): AP = (1/1 + 2/3) / 2 = 5/6; AUC = 3
    # of 4 pairs ordered = 3/4; soft IoU = (0.8 + 0.3) / (1.7 + 2 - 1.1) = 1.1 / 2.6; ECE: one
    # cell per bin, (|0.8 - 1| + |0.4 - 0| + |0.3 - 1| + |0.2 - 0|) / 4 = 0.375.
    t = torch.tensor([[0.9, 0.1], [0.95, 0.3]])
    p = torch.tensor([[0.8, 0.4], [0.3, 0.2]])
    assert float(M.average_precision(t, p)) == pytest.approx(5 / 6, abs=1e-6)
    assert float(M.roc_auc(t, p)) == pytest.approx(0.75, abs=1e-6)
    assert float(M.soft_iou(t, p)) == pytest.approx(1.1 / 2.6, rel=1e-6)
    assert float(M.calibration_error(t, p)) == pytest.approx(0.375, rel=1e-6)
    # on the mask's cells only: (0.9 -> 0.8 +), (0.1 -> 0.4 -): perfect ranking
    mask = torch.tensor([[1, 1], [0, 0]])
    assert float(M.roc_auc(t, p, mask)) == pytest.approx(1.0)
    assert float(M.soft_iou(t, p, mask)) == pytest.approx(0.8 / (1.2 + 1 - 0.8))
    # the class, per step, pooled over the batch: the same numbers, and the vacuous p = 0.5
    # with one occupied cell in four: AUC 1/2, AP = r = 1/4, soft IoU r / (1 + r), ECE |0.5 - r|
    tv = torch.tensor([[0.9, 0.1], [0.1, 0.1]])
    metric = M.OccupancyScores(2)
    metric.update(torch.stack([t, tv])[None], torch.stack([p, torch.full_like(p, 0.5)])[None])
    res = metric.compute()
    assert res["ap"]["per_step"].tolist() == pytest.approx([5 / 6, 0.25], abs=1e-6)
    assert res["auc"]["per_step"].tolist() == pytest.approx([0.75, 0.5])
    assert res["soft_iou"]["per_step"].tolist() == pytest.approx([1.1 / 2.6, 0.2])
    assert res["ece"]["per_step"].tolist() == pytest.approx([0.375, 0.25])
    assert math.isnan(float(res["ap"]["window_se"]))
    # no occupied cell: AP and AUC undefined
    assert math.isnan(float(M.average_precision(torch.zeros(2, 2), p)))


def test_occupancy_scores_binned_equal_torchmetrics_and_approach_the_exact_curve():
    from torchmetrics.classification import BinaryAUROC, BinaryAveragePrecision

    g = torch.Generator().manual_seed(3)
    target = (torch.rand(2, 3, 48, 48, generator=g) > 0.8).float() * 0.95
    pred = (0.6 * target + 0.4 * torch.rand(2, 3, 48, 48, generator=g)).clamp(0, 1)
    mask = torch.rand(2, 3, 48, 48, generator=g) > 0.5
    for dynamic in (False, True):
        metric = M.OccupancyScores(3, dynamic=dynamic)
        metric.update(target, pred, mask if dynamic else None)
        res = metric.compute()
        for step in range(3):
            keep = mask[:, step] if dynamic else torch.ones_like(mask[:, step])
            p, t = pred[:, step][keep], (target[:, step][keep] >= 0.85).long()
            ap, auc = BinaryAveragePrecision(thresholds=200), BinaryAUROC(thresholds=200)
            ap.update(p, t)
            auc.update(p, t)
            assert float(res["ap"]["per_step"][step]) == float(ap.compute())  # same state
            assert float(res["auc"]["per_step"][step]) == float(auc.compute())
            exact_ap, exact_auc = _exact_ap_auc(p.double().numpy(), t.numpy())
            assert abs(float(res["ap"]["per_step"][step]) - exact_ap) < 5e-3
            assert abs(float(res["auc"]["per_step"][step]) - exact_auc) < 5e-3
            pn, tn = p.double().numpy(), t.numpy()
            iou = (pn * tn).sum() / (pn + tn - pn * tn).sum()
            assert float(res["soft_iou"]["per_step"][step]) == pytest.approx(iou, rel=1e-9)
            b = np.minimum((pn * 10).astype(int), 9)
            ece = sum(abs(pn[b == k].sum() - tn[b == k].sum()) for k in range(10)) / len(pn)
            assert float(res["ece"]["per_step"][step]) == pytest.approx(ece, rel=1e-9)


def test_the_threshold_count_equals_searchsorted():
    from dpocc.occupancy_scores import _count_at_most, _thresholds

    for dtype in (torch.float32, torch.float64):
        edges = _thresholds(200, torch.device("cpu"), dtype)
        p = torch.cat(
            [
                torch.rand(100_000, dtype=dtype),
                edges,  # exactly on every threshold
                torch.nextafter(edges, torch.full_like(edges, -1.0)).clamp(0, 1),  # just below
                torch.tensor([0.0, 1.0], dtype=dtype),
            ]
        )
        assert torch.equal(_count_at_most(edges, p), torch.searchsorted(edges, p, right=True))
