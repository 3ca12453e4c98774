"""Relation network over patch pairs (Santoro et al. 2017): the inter-patch context feature.

For every ordered pair ``(i, j)``, ``i != j``, of valid patches of an object, an MLP maps the
concatenated features ``[f_i, f_j]`` to a pair feature; the context feature is their max
(the paper's "adaptive pooling of the pair-wise features"). Ordered pairs keep the MLP free
of any assumed symmetry between the two slots, as in the paper's "concatenate the per-patch
features for every two patches".
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["RelationNetwork"]


class RelationNetwork(nn.Module):
    """Pair MLP (Linear + ReLU per layer) max-pooled over the valid ordered pairs.

    Args:
        in_channels: D, the size of one patch feature; the pair MLP's input is ``2 D``.
        channels: widths of the pair MLP; the last is the context size.
    """

    def __init__(self, in_channels: int, channels: Sequence[int]):
        super().__init__()
        if len(channels) == 0:
            raise ValueError("channels: expected at least one layer width, found none")
        layers: list[nn.Module] = []
        width = 2 * in_channels
        for c in channels:
            layers += [nn.Linear(width, c), nn.ReLU()]
            width = c
        self.mlp = nn.Sequential(*layers)
        self.out_channels = width

    def forward(self, features: torch.Tensor,
                mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Context feature of each object.

        Args:
            features: (B, P, D) per-patch features (padded rows are ignored).
            mask: (B, P) bool, True for real patches.

        Returns:
            context (B, out_channels), zeros for an object with fewer than two patches, and
            has_pairs (B,) bool, True where the object has at least one pair.
        """
        B, P, D = features.shape
        if mask.shape != (B, P):
            raise ValueError(f"mask: expected shape {(B, P)}, found {tuple(mask.shape)}")
        off_diagonal = ~torch.eye(P, dtype=torch.bool, device=features.device)
        valid = mask[:, :, None] & mask[:, None, :] & off_diagonal            # (B, P, P)
        # The first layer on [f_i, f_j] is W_i f_i + W_j f_j + b: project each patch once
        # (P rows) instead of each pair (P^2 rows of 2D); it was most of the inference time.
        first = self.mlp[0]
        left = features @ first.weight[:, :D].T                               # (B, P, c)
        right = features @ first.weight[:, D:].T
        pairs = left[:, :, None] + right[:, None, :] + first.bias             # (B, P, P, c)
        h = self.mlp[1:](pairs[valid])                                        # (n_pairs, C)
        pooled = torch.full((B * P * P, self.out_channels), float("-inf"),
                            dtype=h.dtype, device=h.device)
        pooled = pooled.index_copy(0, valid.reshape(-1).nonzero().squeeze(1), h)
        context = pooled.view(B, P * P, -1).amax(dim=1)
        has_pairs = valid.flatten(1).any(dim=1)
        return torch.where(has_pairs[:, None], context, torch.zeros_like(context)), has_pairs
