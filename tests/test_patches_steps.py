"""Tests for the public step-by-step wrappers of stablepose.patches.organized (chapter 02)."""

from __future__ import annotations

import numpy as np
import pytest

from stablepose import geometry
from stablepose.camera import Camera, depth_to_points
from stablepose.data.render import Renderer, SensorModel
from stablepose.data.shapes import make_part
from stablepose.patches import PatchParams, auto_cell_size, depth_sigma, extract_patches, organized
from stablepose.patches.organized import (
    assign_pixels,
    cell_statistics,
    classify_regions,
    compatible_components,
    compatible_links,
    merge_planes,
    seed_regions,
)

CAMERA = Camera.tless_primesense()


@pytest.fixture(scope="module")
def crop():
    """A pillow block 0.5 m away (5 planes and a bore), noise-free and noisy object crops."""
    part = make_part("pillow_block")
    T = geometry.make_transform(geometry.random_rotation(np.random.default_rng(0)),
                                np.array([0.0, 0.0, 0.5]))
    result = Renderer([part.mesh], [part.face_surface]).render(CAMERA, [T])
    rows, cols = np.nonzero(result.instance == 0)
    window = (slice(rows.min() - 4, rows.max() + 5), slice(cols.min() - 4, cols.max() + 5))
    out = {}
    for name, depth in (("clean", result.depth),
                        ("noisy", SensorModel().apply(result, np.random.default_rng(1)))):
        points, valid = depth_to_points(depth, CAMERA)
        out[name] = points[window], valid[window] & (result.instance[window] == 0)
    return out


def _steps(points, valid, params=None):
    cells = cell_statistics(points, valid, params)
    comp = compatible_components(cells, params)
    regions = seed_regions(cells, comp, params)
    classified = classify_regions(cells, regions, params)
    models = merge_planes(cells, classified, params)
    return cells, comp, regions, classified, models, assign_pixels(points, valid, cells,
                                                                    models, params)


@pytest.mark.parametrize("name", ["clean", "noisy"])
def test_chained_steps_give_the_patches_of_extract_patches(crop, name):
    points, valid = crop[name]
    *_, models, labels = _steps(points, valid)
    assert labels.shape == valid.shape and labels.dtype == np.int32
    assert np.all(valid[labels >= 0])
    patches = extract_patches(points, valid)
    assert patches
    for patch in patches:
        k = np.bincount(labels.ravel()[patch.pixels]).argmax()
        assert models[k][0] == patch.kind
        np.testing.assert_array_equal(np.flatnonzero(labels.ravel() == k), patch.pixels)


@pytest.mark.parametrize("name", ["clean", "noisy"])
def test_compiled_steps_equal_the_numpy_steps(crop, name):
    """Cell statistics and pixel labels of the numba kernels against the numpy reference."""
    points, valid = crop[name]
    ref = cell_statistics(points, valid, compiled=False)
    cells = cell_statistics(points, valid)
    assert cells.size == ref.size
    for field in ("usable", "planar"):
        np.testing.assert_array_equal(getattr(cells, field), getattr(ref, field))
    np.testing.assert_array_equal(cells.count, ref.count)
    for field in ("s1", "s2", "mean"):
        np.testing.assert_allclose(getattr(cells, field), getattr(ref, field), rtol=1e-12,
                                   atol=1e-15)
    np.testing.assert_allclose(cells.normal, ref.normal, rtol=0, atol=1e-8)
    np.testing.assert_allclose(cells.mse[cells.usable], ref.mse[ref.usable], rtol=1e-6,
                               atol=1e-15)
    assert np.all(np.isinf(cells.mse[~cells.usable]))
    comp = compatible_components(ref)
    assert len(np.unique(comp[ref.planar])) < ref.planar.sum()         # some cells joined
    np.testing.assert_array_equal(comp, compatible_components(ref, compiled=False))
    models = merge_planes(ref, classify_regions(ref, seed_regions(ref, comp)))
    labels = assign_pixels(points, valid, ref, models)
    assert len(np.unique(labels)) > 3
    np.testing.assert_array_equal(labels, assign_pixels(points, valid, ref, models,
                                                        compiled=False))


def test_lowest_mse_breaks_round_off_ties_by_cell_order(crop):
    """Noise-free cells fit with MSEs at float64 round-off: the first of them seeds."""
    cells = cell_statistics(*crop["clean"])
    cand = np.flatnonzero(cells.usable)[:4]
    cells.mse[cand] = [3e-17, 1e-17, 2e-17, 5e-17]
    assert organized._lowest_mse(cells, cand) == 0
    cells.mse[cand[2]] = -1e-9                              # a real difference still wins
    assert organized._lowest_mse(cells, cand) == 2


def test_cell_statistics_planarity_and_cell_size(crop):
    points, valid = crop["clean"]
    cells = cell_statistics(points, valid)
    H, W = valid.shape
    assert cells.size == auto_cell_size(H, W)          # noise-free depth keeps the small cells
    assert (cells.gh, cells.gw) == (-(-H // cells.size), -(-W // cells.size))
    assert np.all(cells.usable[cells.planar])
    bound = PatchParams().planar_k * depth_sigma(cells.mean[:, 2], PatchParams())
    np.testing.assert_array_equal(cells.planar, cells.usable & (cells.mse <= bound**2))
    assert np.allclose(np.linalg.norm(cells.normal[cells.usable], axis=1), 1.0)
    assert np.all(np.sum(cells.normal[cells.usable] * cells.mean[cells.usable], axis=1) < 0)
    assert cell_statistics(*crop["noisy"]).size > cells.size  # noise grows the cells
    fixed = cell_statistics(points, valid, PatchParams(cell_size=6))
    assert fixed.size == 6


def test_regions_are_disjoint_components_and_models_are_complete(crop):
    cells, comp, regions, classified, models, _ = _steps(*crop["clean"])
    assert len(comp) == cells.gh * cells.gw
    seen = np.concatenate(regions)
    assert len(np.unique(seen)) == len(seen), "regions overlap"
    assert np.all(cells.planar[seen])
    for region in regions:
        assert len(np.unique(comp[region])) == 1
    kinds = [kind for kind, _, _ in classified]
    assert "cylinder" in kinds and kinds.count("plane") >= 4
    for kind, idx, model in models:
        keys = {"normal", "offset"} if kind == "plane" else {"axis_point", "axis_dir", "radius"}
        assert keys <= set(model) and len(idx) > 0
    assert len(models) <= len(classified)


def test_steps_bad_input():
    assert cell_statistics(np.full((40, 40, 3), np.nan)) is None
    pts = np.zeros((40, 48, 3))
    pts[..., 2] = 0.5
    cells = cell_statistics(pts)
    with pytest.raises(ValueError, match="cells"):
        assign_pixels(pts[:20], None, cells, [])
    with pytest.raises(ValueError, match="points"):
        cell_statistics(np.zeros((40, 40)))


def test_batched_plane_fits_equal_lapack():
    """The closed-form cell fits against numpy's eigh, flat, curved and degenerate cells."""
    rng = np.random.default_rng(0)
    R = geometry.random_rotation(rng)
    pts = rng.normal(size=(500, 50, 3)) * rng.uniform([0.005, 0.005, 0.0], [0.02, 0.02, 0.002],
                                                       size=(500, 1, 3))
    pts = pts @ R.T + [0.1, -0.05, 0.8]
    pts[:3] = pts[:3, :1]                                       # a point: no normal at all
    count, s1, s2 = np.full(len(pts), 50.0), pts.sum(axis=1), np.einsum("kni,knj->kij", pts, pts)
    m, vals, normal = organized._fit_sums(count, s1, s2)
    cov = s2 / 50.0 - m[:, :, None] * m[:, None, :]            # the scatter both fits see
    ref_vals, ref_vecs = np.linalg.eigh(cov)
    scale = np.abs(cov).max(axis=(1, 2))[:, None]
    assert np.all(np.abs(vals - np.maximum(ref_vals, 0.0)) <= 1e-12 * scale)
    assert np.allclose(np.linalg.norm(normal, axis=1), 1.0)
    defined = ref_vals[:, 1] > 1e-6 * ref_vals[:, 2]           # a unique smallest direction
    assert defined.sum() > 400
    assert np.all(np.abs(np.sum(normal * ref_vecs[:, :, 0], axis=1))[defined] > 1 - 1e-9)


@pytest.mark.parametrize("name", ["clean", "noisy"])
def test_components_equal_a_sparse_graph_search(crop, name):
    """Labelling the link image gives the partition scipy's connected_components gives."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    cells = cell_statistics(*crop[name])
    comp = compatible_components(cells)
    a, b = compatible_links(cells)
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(cells.gh * cells.gw,) * 2)
    reference = connected_components(graph, directed=False)[1]
    assert len(a) > 10
    # The same partition: component ids map one to one.
    pairs = np.unique(np.stack([comp, reference]), axis=1)
    assert len(np.unique(pairs[0])) == len(np.unique(pairs[1])) == pairs.shape[1]
