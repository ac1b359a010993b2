"""A voxel cache of a body's exact distance: the baseline a learned field has to beat (pytorch_volumetric's
idea, written for this project's Field contract).

``VoxelGrid(body, spacing, padding)`` samples the exact signed distance on a regular grid over the body's
bounding box grown by ``padding`` and answers by trilinear interpolation, the gradient being the interpolated
central differences of the grid. Outside the grid it answers the distance to the grid's box plus the value
at the nearest grid point, an upper bound that is right far away. ``voxel_link_field`` builds one grid per rigid
group and composes them like the per-link model (``LinkField``), so a configuration needs no new grid.
"""

from __future__ import annotations

import numpy as np
import torch

from redsdf.geometry.bodies import Body
from redsdf.model.links import CompositionConfig, LinkField

_CHUNK = 200_000  # grid points per exact-distance call


class VoxelGrid:
    """The exact distance of ``body`` on a grid of ``spacing`` metres, ``padding`` metres around its box.

    Calling it with x (M, 3) float32 metres in the body's frame gives distance (M,) metres and gradient (M, 3).
    """

    def __init__(self, body: Body, spacing: float = 0.005, padding: float = 0.10):
        from redsdf.geometry.exact import ExactDistance

        if spacing <= 0 or padding < 0:
            raise ValueError(f"need spacing > 0 and padding >= 0, got {spacing}, {padding}")
        low, high = body.bounds[0] - padding, body.bounds[1] + padding
        self.shape = tuple(int(n) for n in np.ceil((high - low) / spacing).astype(int) + 1)
        self.low = torch.tensor(low, dtype=torch.float32)
        self.spacing = float(spacing)
        self.high = self.low + torch.tensor([(n - 1) * spacing for n in self.shape], dtype=torch.float32)
        self._cells = (torch.tensor(self.shape, dtype=torch.float32) - 1).clamp_min(1)  # grid_sample's scale
        axes = [low[k] + spacing * np.arange(self.shape[k]) for k in range(3)]
        points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        exact = ExactDistance(body)
        values = np.concatenate([exact(points[k:k + _CHUNK])[0] for k in range(0, len(points), _CHUNK)])
        grid = torch.tensor(values.reshape(self.shape), dtype=torch.float32)
        gradient = torch.stack(torch.gradient(grid, spacing=self.spacing), dim=-1)  # (X, Y, Z, 3) per metre
        # One (1, 4, X, Y, Z) volume: value and gradient interpolated by one grid_sample.
        self._table = torch.cat([grid.unsqueeze(-1), gradient], dim=-1).permute(3, 0, 1, 2).unsqueeze(0).contiguous()

    @property
    def nbytes(self) -> int:
        return self._table.numel() * self._table.element_size()

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        inside = torch.minimum(torch.maximum(x, self.low), self.high)
        out = self._trilinear((inside - self.low) / self.spacing)
        gap = x - inside  # zero inside the grid
        gap_norm = torch.linalg.vector_norm(gap, dim=1, keepdim=True)
        gradient = torch.where(gap_norm > 0, gap / gap_norm.clamp_min(1e-12), out[:, 1:])
        return out[:, 0] + gap_norm[:, 0], gradient

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return self(x)[0]

    def _trilinear(self, index: torch.Tensor) -> torch.Tensor:
        """(M, 4) value and gradient interpolated at fractional grid indices (M, 3)."""
        unit = 2 * index / self._cells - 1  # grid_sample's [-1, 1], align_corners=True
        grid = unit.flip(1).view(1, 1, 1, -1, 3)  # its last axis runs (W, H, D) = (z, y, x)
        out = torch.nn.functional.grid_sample(self._table, grid, mode="bilinear", align_corners=True)
        return out.view(4, -1).T


def voxel_link_field(body, spacing: float = 0.005, padding: float = 0.10,
                     config: CompositionConfig | None = None) -> LinkField:
    """One VoxelGrid per rigid group of an ArticulatedBody, composed through its kinematics as ``LinkField``."""
    queries = {g.frame: VoxelGrid(g.body, spacing, padding) for g in body.rigid_groups()}
    field = LinkField.from_body(body, queries, config)
    for group in field.groups:
        group.value = queries[group.name].value
    field.metadata = {"body": body.describe(), "voxels": {"spacing_m": spacing, "padding_m": padding,
                      "bytes": sum(q.nbytes for q in queries.values())}}
    return field
