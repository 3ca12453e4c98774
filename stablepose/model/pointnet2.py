"""PointNet++ (Qi et al., NeurIPS 2017) in pure torch: sampling, grouping, set abstraction.

No compiled extensions: farthest point sampling is a loop over the samples (each step is a
vectorised distance update over the whole batch), ball query is one ``torch.cdist`` and one
``topk``, grouping is advanced indexing. Everything runs on CPU or GPU alike.

Shapes: ``B`` batch, ``N`` input points, ``S`` sampled centroids, ``k`` neighbours per
centroid, ``C`` feature channels. Coordinates are metres; the radii of the profiles assume
objects of a few centimetres to a few decimetres (T-LESS, YCB-Video).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
from torch import nn

__all__ = [
    "farthest_point_sample",
    "ball_query",
    "index_points",
    "SharedMLP",
    "SetAbstraction",
    "GroupAll",
    "fold_batch_norm",
]


def _check_points(points: torch.Tensor, name: str) -> None:
    if not isinstance(points, torch.Tensor) or points.ndim != 3 or points.shape[-1] != 3:
        found = tuple(points.shape) if isinstance(points, torch.Tensor) else type(points).__name__
        raise ValueError(f"{name}: expected a tensor of shape (B, N, 3), found {found}")


@torch.no_grad()
def farthest_point_sample(points: torch.Tensor, n_samples: int, start: int = 0,
                          seed: int | None = None, reference_path: bool = False
                          ) -> torch.Tensor:
    """Indices of ``n_samples`` points chosen by farthest point sampling.

    The first sample is ``start`` (or, with ``seed``, a random index per cloud drawn from a
    ``torch.Generator`` seeded with it); every next sample is the point whose squared
    distance to the already chosen set is largest (ties: the lowest index).

    Args:
        points: (B, N, 3) float, metres.
        n_samples: S, with ``1 <= S <= N``.
        start: index of the first sample, used when ``seed`` is None.
        seed: if given, the first sample of each cloud is drawn at random with this seed.
        reference_path: the torch loop on a CPU too (on other devices it is the only path;
            on a CPU the compiled one, :mod:`stablepose.model.kernels`, is the default).

    Returns:
        (B, S) long indices into the N axis, distinct within each cloud.
    """
    _check_points(points, "points")
    B, N, _ = points.shape
    if not 1 <= n_samples <= N:
        raise ValueError(f"n_samples: expected 1 <= n_samples <= N={N}, found {n_samples}")
    if seed is None:
        if not 0 <= start < N:
            raise ValueError(f"start: expected 0 <= start < N={N}, found {start}")
        current = torch.full((B,), start, dtype=torch.long, device=points.device)
    else:
        gen = torch.Generator().manual_seed(seed)
        current = torch.randint(N, (B,), generator=gen).to(points.device)
    if points.device.type == "cpu" and not reference_path:
        from stablepose.model.kernels import farthest_points

        return torch.from_numpy(farthest_points(points.detach().contiguous().numpy(),
                                                n_samples, current.numpy()))
    batch = torch.arange(B, device=points.device)
    chosen = torch.empty(B, n_samples, dtype=torch.long, device=points.device)
    nearest = torch.full((B, N), float("inf"), dtype=points.dtype, device=points.device)
    for s in range(n_samples):
        chosen[:, s] = current
        last = points[batch, current]                                  # (B, 3)
        nearest = torch.minimum(nearest, ((points - last[:, None]) ** 2).sum(-1))
        current = nearest.argmax(dim=1)
    return chosen


@torch.no_grad()
def ball_query(points: torch.Tensor, centroids: torch.Tensor, radius: float,
               k: int) -> torch.Tensor:
    """The first ``k`` points (in index order) within ``radius`` of each centroid.

    As in PointNet++: when fewer than ``k`` points lie in the ball, the slots left over
    repeat the first point found; a centroid with no point in its ball (not possible when
    the centroids are drawn from ``points``) gets its nearest point.

    Args:
        points: (B, N, 3) float, metres.
        centroids: (B, S, 3) float, metres.
        radius: ball radius, metres, > 0.
        k: neighbours per centroid, >= 1 (may exceed N; slots then repeat).

    Returns:
        (B, S, k) long indices into the N axis.
    """
    _check_points(points, "points")
    _check_points(centroids, "centroids")
    if centroids.shape[0] != points.shape[0]:
        raise ValueError(f"centroids: expected batch {points.shape[0]}, "
                         f"found {centroids.shape[0]}")
    if not radius > 0 or k < 1:
        raise ValueError(f"ball_query: expected radius > 0 and k >= 1, found {radius}, {k}")
    N = points.shape[1]
    dist2 = torch.cdist(centroids, points) ** 2                        # (B, S, N)
    inside = dist2 <= radius * radius
    # Key = index for points inside the ball, N + index outside: the k smallest keys are the
    # first k inside points in index order, followed by outside points where too few are in.
    order = torch.arange(N, device=points.device).expand_as(dist2)
    key = torch.where(inside, order, order + N)
    k_eff = min(k, N)
    idx = key.topk(k_eff, dim=-1, largest=False, sorted=True).values
    found = idx < N
    first = torch.where(found[..., :1], idx[..., :1], dist2.argmin(-1, keepdim=True))
    idx = torch.where(found, idx, first)
    if k_eff < k:
        idx = torch.cat([idx, first.expand(*idx.shape[:-1], k - k_eff)], dim=-1)
    return idx


def index_points(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Gather rows per cloud: ``out[b, ...] = values[b, idx[b, ...]]``.

    Args:
        values: (B, N, C) any dtype.
        idx: (B, ...) long indices into the N axis.

    Returns:
        (B, ..., C).
    """
    B = values.shape[0]
    batch = torch.arange(B, device=values.device).view(B, *([1] * (idx.ndim - 1)))
    return values[batch, idx]


class SharedMLP(nn.Module):
    """The same MLP on every point (a 1x1 convolution): Linear, BatchNorm, ReLU per layer.

    Applies over the last axis of any ``(..., C_in)`` tensor; BatchNorm statistics are taken
    over all leading axes together, as a 1x1 convolution with BatchNorm2d would.
    """

    def __init__(self, in_channels: int, channels: Sequence[int]):
        super().__init__()
        if len(channels) == 0:
            raise ValueError("channels: expected at least one layer width, found none")
        layers: list[nn.Module] = []
        for c in channels:
            layers += [nn.Linear(in_channels, c, bias=False), nn.BatchNorm1d(c), nn.ReLU()]
            in_channels = c
        self.net = nn.Sequential(*layers)
        self.out_channels = in_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x.reshape(-1, x.shape[-1])).reshape(*x.shape[:-1], self.out_channels)

    @property
    def first(self) -> nn.Linear:
        """The first layer's Linear (no bias, unless :meth:`fold` gave it one):
        ``forward(x) == after_first(first(x))``."""
        return self.net[0]

    def after_first(self, h: torch.Tensor) -> torch.Tensor:
        """Every layer after the first Linear, on its output ``h (..., C_1)``."""
        return self.net[1:](h.reshape(-1, h.shape[-1])).reshape(*h.shape[:-1],
                                                                self.out_channels)

    @torch.no_grad()
    def fold(self) -> None:
        """Fold each BatchNorm's running statistics into the Linear before it (in place):
        ``gamma (W x - mean) / sqrt(var + eps) + beta`` is one Linear with a bias, so an
        inference pass skips a pass over every layer's output. Only for a module in eval mode
        (training normalises by the batch's own statistics)."""
        if self.training:
            raise ValueError("SharedMLP.fold: expected a module in eval mode (call .eval())")
        for i in range(0, len(self.net), 3):
            linear, norm = self.net[i], self.net[i + 1]
            if not isinstance(norm, nn.BatchNorm1d):
                continue                                        # folded already
            scale = norm.weight / torch.sqrt(norm.running_var + norm.eps)
            linear.weight.mul_(scale[:, None])       # in place: no new layer, no random init
            linear.bias = nn.Parameter(norm.bias - norm.running_mean * scale)
            self.net[i + 1] = nn.Identity()


class SetAbstraction(nn.Module):
    """Set abstraction, single- or multi-scale grouping (MSG).

    Samples ``n_centroids`` by farthest point sampling, and for each scale gathers ``k``
    neighbours within ``radius``, runs a shared MLP on ``[xyz - centroid, features]`` and
    max-pools over the neighbours; the scales' outputs are concatenated. One scale is the
    single-scale set abstraction.

    The first Linear of each scale's MLP is linear in ``[xyz - centroid, features]``, so it
    is applied once per point and then gathered: ``W [x_j - c, f_j] = (W [x_j, f_j])
    - W_xyz c``. The same numbers as gathering first (to float rounding), with the widest
    layer run on N points instead of S x k neighbours.

    Args:
        n_centroids: S.
        radii: one radius per scale, metres.
        ks: neighbours per scale.
        in_channels: C of the input features (0 for xyz only).
        mlps: one tuple of layer widths per scale.
    """

    def __init__(self, n_centroids: int, radii: Sequence[float], ks: Sequence[int],
                 in_channels: int, mlps: Sequence[Sequence[int]]):
        super().__init__()
        if not (len(radii) == len(ks) == len(mlps) >= 1):
            raise ValueError(f"SetAbstraction: radii, ks and mlps need one entry per scale, "
                             f"found {len(radii)}, {len(ks)}, {len(mlps)}")
        self.n_centroids = n_centroids
        self.radii = tuple(float(r) for r in radii)
        self.ks = tuple(int(k) for k in ks)
        self.mlps = nn.ModuleList(SharedMLP(in_channels + 3, m) for m in mlps)
        self.out_channels = sum(m.out_channels for m in self.mlps)
        self.reference_path = False
        """True: gather the neighbours before the first layer and sample the centroids with
        the torch loop on a CPU too (the earlier, slower path;
        kept for ``benchmarks/bench_train.py`` and its test until the ratio is recorded)."""

    def forward(self, xyz: torch.Tensor,
                features: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Args: xyz (B, N, 3) metres; features (B, N, C) or None.

        Returns:
            centroids (B, S, 3) metres and their features (B, S, out_channels).
        """
        if xyz.shape[1] < self.n_centroids:
            raise ValueError(f"xyz: set abstraction samples {self.n_centroids} centroids, "
                             f"found only {xyz.shape[1]} points")
        centroids = index_points(xyz, farthest_point_sample(
            xyz, self.n_centroids, reference_path=self.reference_path))
        idxs = [ball_query(xyz, centroids, radius, k)                   # (B, S, k) each
                for radius, k in zip(self.radii, self.ks, strict=True)]
        if self.reference_path:
            outs = []
            for idx, mlp in zip(idxs, self.mlps, strict=True):
                grouped = index_points(xyz, idx) - centroids[:, :, None]  # (B, S, k, 3)
                if features is not None:
                    grouped = torch.cat([grouped, index_points(features, idx)], dim=-1)
                outs.append(mlp(grouped).amax(dim=2))                   # (B, S, C_s)
            return centroids, torch.cat(outs, dim=-1)
        # All scales' first layers in one product: W [x_j, f_j] per point, W_xyz c (less the
        # bias of a folded layer, see SharedMLP.fold) per centroid.
        weight = torch.cat([mlp.first.weight for mlp in self.mlps])     # (sum C_1, 3 + C)
        inputs = xyz if features is None else torch.cat([xyz, features], dim=-1)
        per_point = (inputs @ weight.T).split([m.first.out_features for m in self.mlps], -1)
        per_centroid = centroids @ weight[:, :3].T
        if any(mlp.first.bias is not None for mlp in self.mlps):
            per_centroid = per_centroid - torch.cat([
                weight.new_zeros(mlp.first.out_features) if mlp.first.bias is None
                else mlp.first.bias for mlp in self.mlps])
        per_centroid = per_centroid.split([m.first.out_features for m in self.mlps], -1)
        outs = [mlp.after_first(index_points(p, idx) - c[:, :, None]).amax(dim=2)
                for idx, mlp, p, c in zip(idxs, self.mlps, per_point, per_centroid, strict=True)]
        return centroids, torch.cat(outs, dim=-1)


class GroupAll(nn.Module):
    """The last PointNet++ layer: shared MLP on ``[xyz, features]`` of all points, max-pooled.

    ``xyz`` is used as given (the network centres clouds on the object's mean, so these are
    positions relative to the object).
    """

    def __init__(self, in_channels: int, mlp: Sequence[int]):
        super().__init__()
        self.mlp = SharedMLP(in_channels + 3, mlp)
        self.out_channels = self.mlp.out_channels

    def forward(self, xyz: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """Args: xyz (B, S, 3); features (B, S, C). Returns (B, out_channels)."""
        return self.mlp(torch.cat([xyz, features], dim=-1)).amax(dim=1)


def fold_batch_norm(module: nn.Module) -> nn.Module:
    """An inference copy of ``module`` (in eval mode) with every :class:`SharedMLP`'s
    BatchNorm folded into its Linear layers (:meth:`SharedMLP.fold`): the same outputs to
    float rounding, for a network that will not be trained further."""
    folded = copy.deepcopy(module).eval()
    for mlp in folded.modules():
        if isinstance(mlp, SharedMLP):
            mlp.fold()
    return folded
