"""PointNet++ building blocks against brute-force numpy references."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stablepose.model.pointnet2 import (
    GroupAll,
    SetAbstraction,
    ball_query,
    farthest_point_sample,
    index_points,
)

pytestmark = pytest.mark.usefixtures("torch_one_thread")


def _cloud(B=3, N=200, seed=0):
    return torch.from_numpy(np.random.default_rng(seed).uniform(-0.05, 0.05, (B, N, 3)))


def _fps_reference(points: np.ndarray, n: int, start: int) -> list[int]:
    chosen = [start]
    for _ in range(n - 1):
        d = np.min([np.sum((points - points[c]) ** 2, axis=1) for c in chosen], axis=0)
        chosen.append(int(np.argmax(d)))
    return chosen


def test_fps_matches_brute_force():
    pts = _cloud()
    idx = farthest_point_sample(pts, 32, start=5)
    assert idx.shape == (3, 32) and idx.dtype == torch.long
    for b in range(3):
        assert idx[b].tolist() == _fps_reference(pts[b].numpy(), 32, 5)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fps_compiled_path_is_the_torch_loop(dtype):
    """On a CPU the compiled sampler picks the torch loop's indices, ties included (repeated
    points, a cloud of one point repeated), for both float types and a seeded start."""
    torch.manual_seed(1)
    pts = torch.rand(6, 128, 3, dtype=dtype)
    pts[:, 40:60] = pts[:, 7:8]           # ties between equally far points
    pts[5] = 0.25                         # every distance 0
    for kwargs in ({"start": 3}, {"seed": 11}):
        compiled = farthest_point_sample(pts, 32, **kwargs)
        assert compiled.dtype == torch.long
        assert torch.equal(compiled, farthest_point_sample(pts, 32, reference_path=True,
                                                           **kwargs))


def test_fps_seeded_start_is_reproducible_and_distinct():
    pts = _cloud()
    a = farthest_point_sample(pts, 50, seed=7)
    assert torch.equal(a, farthest_point_sample(pts, 50, seed=7))
    assert all(len(set(row.tolist())) == 50 for row in a)
    for b in range(3):
        assert a[b].tolist() == _fps_reference(pts[b].numpy(), 50, int(a[b, 0]))


def test_fps_rejects_bad_input():
    with pytest.raises(ValueError, match="n_samples"):
        farthest_point_sample(_cloud(N=10), 11)
    with pytest.raises(ValueError, match="points"):
        farthest_point_sample(torch.zeros(10, 3), 2)


@pytest.mark.parametrize("radius,k", [(0.01, 8), (0.03, 16), (0.2, 300)])
def test_ball_query_matches_brute_force(radius, k):
    pts = _cloud()
    cents = index_points(pts, farthest_point_sample(pts, 20))
    idx = ball_query(pts, cents, radius, k)
    assert idx.shape == (3, 20, k)
    p, c = pts.numpy(), cents.numpy()
    for b in range(3):
        for s in range(20):
            inside = np.flatnonzero(np.sum((p[b] - c[b, s]) ** 2, axis=1) <= radius ** 2)
            expected = list(inside[:k]) + [inside[0]] * (k - min(k, len(inside)))
            assert idx[b, s].tolist() == expected


def test_ball_query_empty_ball_gives_nearest_point():
    pts = _cloud(B=1, N=50)
    far = torch.full((1, 1, 3), 1.0, dtype=pts.dtype)
    idx = ball_query(pts, far, 0.01, 4)
    nearest = int(np.argmin(np.sum((pts[0].numpy() - 1.0) ** 2, axis=1)))
    assert idx[0, 0].tolist() == [nearest] * 4


def test_set_abstraction_shapes_and_permutation_invariance():
    torch.manual_seed(0)
    pts = _cloud(B=2, N=128).float()
    sa = SetAbstraction(16, (0.02, 0.04), (8, 16), 0, ((16, 32), (16, 16))).eval()
    cents, feats = sa(pts, None)
    assert cents.shape == (2, 16, 3) and feats.shape == (2, 16, 48)
    head = GroupAll(48, (32,)).eval()
    g = head(cents, feats)
    assert g.shape == (2, 32)
    # Group-all pooling does not depend on the order of its inputs.
    perm = torch.randperm(16)
    torch.testing.assert_close(head(cents[:, perm], feats[:, perm]), g)


@pytest.mark.parametrize("in_channels", [0, 5])
def test_set_abstraction_first_layer_per_point_equals_gathering_first(in_channels):
    # float64, so that near-ties in the max-pool cannot flip between the two roundings.
    torch.manual_seed(0)
    pts = _cloud(B=2, N=128).requires_grad_()
    feats = torch.randn(2, 128, in_channels, dtype=torch.float64) if in_channels else None
    sa = SetAbstraction(16, (0.02, 0.04), (8, 16), in_channels, ((16, 32), (24, 16))).double()
    results = []
    for reference in (True, False):
        sa.reference_path = reference
        sa.zero_grad()
        pts.grad = None
        cents, out = sa(pts, feats)
        (out * torch.linspace(-1, 1, out.shape[-1], dtype=out.dtype)).sum().backward()
        results.append([out, pts.grad, *(p.grad for p in sa.parameters())])
    assert results[0][0].abs().max() > 0.1                      # not a trivial output
    for reference, fast in zip(*results, strict=True):
        torch.testing.assert_close(fast, reference, rtol=1e-10, atol=1e-12)


def test_set_abstraction_too_few_points():
    sa = SetAbstraction(16, (0.02,), (8,), 0, ((16,),))
    with pytest.raises(ValueError, match="16 centroids"):
        sa(_cloud(B=1, N=10).float(), None)
