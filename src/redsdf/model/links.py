"""The per-link kind of model: one small static field per rigid group of links, learned once in the group's own
frame, composed through the batched kinematics.

A link's shape does not depend on q; only where it is does. So instead of one network that learns how every
surface moves with q (``ReDSDFNet`` with dof > 0), ``LinkField`` asks each group's field in that group's frame
and takes the minimum over groups (the body is their union), then blends into the distance to the body's
centre far away as eq. 1-2 do, so that any scale still holds:

    d(x, q) = (1 - s) min_g d_g(T_g(q)^-1 x) + s ||x - x_c||,    s = sigmoid(alpha (||x - x_c|| / R - rho))

with R the body's bounding radius and (alpha, rho) fixed (``CompositionConfig``). A group's network is trusted
where its data reached (``LinkGroup.reach``, the far rows' outer edge: 5 of its radii); beyond, the distance to
the nearest vertex of its convex hull takes over (an upper bound whose relative error falls as size^2 / distance^2),
handed over linearly in the last fifth of the reach. The groups' own networks blend into their own centres'
distances there, which is off by up to a group's radius: on TIAGo++ 5.9 % at 3 to 5 body radii.

A group may be served by several networks in its frame, each learned on a cluster of its whole closed pieces
(``redsdf.geometry.bodies.split_by_place``): the minimum over them is still the union, so nothing below tells a
cluster from a group, and "group" means either. Branch and bound picks the networks to ask, in one round: a
network whose nearest piece box (or bounding sphere) lies farther from x than the nearest of all networks' surface
anchors (points on their surfaces: an upper bound of the body's distance) cannot hold the minimum, nor one that
lies beyond a cutoff (a controller's kappa), and beyond the blend (s = 1 to float32) none is asked. All the
candidate (point, network) pairs then go through one stacked pass (``redsdf.model.stacked``): one batched product
per layer, value and gradient in closed form. The gradient in x is each group's gradient turned back into the base
frame; the gradient in q is -(grad_x d_g) . J_g(x), with J_g(x) the velocity of x as a point fixed to the
group (the closed-form point Jacobians of the chain). With ``smooth`` > 0 the minimum is the smooth one,
-k log sum exp(-d_g / k), so that the gradient stays continuous across link boundaries.

Peers: RDF (Li et al. 2023, Bernstein polynomials per link), RNDF (ICRA 2025, per-link network outputs).

Its length is the query's: pruning, the stacked pass, the far-field hand-over and the q-gradient belong together,
and the kind's own checkpoint format and scaling sit beside them so that the format knows no other module.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from redsdf.errors import InputError
from redsdf.geometry.kinematics import Chain
from redsdf.model.field import Field, LearnedField
from redsdf.model.redsdf import ReDSDFNet
from redsdf.model.stacked import StackedNetworks

LinkQuery = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]  # x (M, 3) group frame -> d (M,), grad (M, 3)
_FAR = 1.0 - 1e-6  # s above this: the blend alone answers, no group is asked


@dataclass(frozen=True)
class CompositionConfig:
    """How the groups' fields make the body's."""

    smooth: float = 0.0  # metres: k of the smooth minimum; 0 is the exact minimum. The smooth minimum is at
    # most k log(number of groups near x) below the minimum
    blend_radii: float = 10.0  # rho of eq. 2, in body radii: beyond it the body hands over to ||x - x_c||.
    # The groups' own fields blend into their own centres' distances, right at any scale already; the body's
    # blend makes the far answer cost nothing (no group is asked where s = 1)
    blend_sharpness: float = 2.0  # alpha of eq. 2 per body radius: s < 1e-4 within 5 radii of x_c

    def __post_init__(self) -> None:
        if self.smooth < 0 or self.blend_radii <= 0 or self.blend_sharpness <= 0:
            raise ValueError(f"need smooth >= 0, blend_radii > 0 and blend_sharpness > 0, got {asdict(self)}")


@dataclass
class LinkGroup:
    """One rigid group: where it sits on the chain, its bounding sphere in its frame, and its field there."""

    name: str  # the chain link whose frame holds the group
    centre: np.ndarray  # (3,) metres, bounding-sphere centre in the group frame
    radius: float  # metres
    query: LinkQuery
    value: Callable[[torch.Tensor], torch.Tensor] | None = None  # x (M, 3) -> d (M,), when cheaper than query
    net: torch.nn.Module | None = None  # the learned field, for checkpoints
    reach: float = float("inf")  # metres from ``centre`` within which ``query`` is trusted
    anchors: torch.Tensor | None = None  # (K, 3) convex-hull vertices in the group frame: the answer beyond reach
    label: str = ""  # the network's own name where several serve one frame (FRAME.K); "" is ``name``
    surface: torch.Tensor | None = None  # (S, 3) points on its surface, group frame: the nearest bounds the
    # distance from above (without them, the hull vertices, which lie on the surface too, serve)
    boxes: torch.Tensor | None = None  # (K, 2, 3) lower and upper corners of each of its pieces' boxes, group frame,
    # metres: the nearest box bounds the distance from below far more tightly than the bounding sphere
    scale: float = 1.0  # the group's links scaled by this about its frame (a taller person): ``query`` is still
    # the unscaled field, answered as scale * d(x / scale); centre, radius, reach, anchors, surface and boxes are
    # the scaled group's (``LinkField.scaled``)


class LinkField(Field):
    """The distance to an articulated body as the minimum over its rigid groups' fields (module docstring).

    Args:
        chain: the body's kinematics; q holds ``chain.joint_names``.
        groups: one LinkGroup per rigid group (``ArticulatedBody.rigid_groups``), in any order.
        base: (4, 4) pose of the chain's root in the body's base frame (a y-up model turned z-up).
        centre: (3,) x_c in the base frame, metres; radius: R, metres (the body's reach).
        batched: answer all groups' networks in one stacked pass (``redsdf.model.stacked``) when every group has
            a ReDSDF network; False asks group by group (the reference the stacked pass is tested against).
    """

    def __init__(self, chain: Chain, groups: list[LinkGroup], base: np.ndarray, centre: np.ndarray, radius: float,
                 body_name: str = "", config: CompositionConfig | None = None, metadata: dict | None = None,
                 batched: bool = True):
        if not groups:
            raise ValueError("a LinkField needs at least one group")
        unknown = [g.name for g in groups if g.name not in chain.link_index]
        if unknown:
            raise ValueError(f"groups on links the chain does not have: {', '.join(unknown)}")
        self.chain, self.groups = chain, list(groups)
        self.config = config or CompositionConfig()
        self.body_name, self.joint_names = body_name, tuple(chain.joint_names)
        # No group learned anything about q: the field answers wherever the kinematics do, within the URDF's
        # limits, whatever narrower range the chain (or a checkpoint's record of it) was sampled in
        self.joint_limits = kinematic_limits(chain) if self.joint_names else None
        self.metadata = metadata or {}
        base = np.asarray(base, dtype=np.float64)
        self._base = base
        self._base_rotation = torch.tensor(base[:3, :3], dtype=torch.float32)
        self._base_translation = torch.tensor(base[:3, 3], dtype=torch.float32)
        self._centre = torch.tensor(np.asarray(centre, dtype=np.float64), dtype=torch.float32)
        self.radius = float(radius)
        self._centre_root = (self._centre - self._base_translation) @ self._base_rotation  # x_c in the root frame
        # The kinematics of the groups' frames alone: fixed links between them folded away, far fewer products
        self._pose_chain = _frames_chain(chain, [g.name for g in self.groups])
        self._frames = np.array([self._pose_chain.link_index[g.name] for g in self.groups])
        self._group_centres = torch.tensor(np.array([g.centre for g in self.groups]), dtype=torch.float32)
        self._group_radii = torch.tensor([g.radius for g in self.groups], dtype=torch.float32)
        width = max([len(g.boxes) for g in self.groups if g.boxes is not None], default=0)
        self._boxes = None if width == 0 else torch.stack([  # (G, K, 2, 3); a group without boxes gets its sphere's
            _repeated(g.boxes if g.boxes is not None else _sphere_box(g), width) for g in self.groups])
        if self._boxes is not None:  # (3, G, K, 1) each: coordinates first, as _box_distance takes them
            self._box_low, self._box_high = (self._boxes[:, :, k].permute(2, 0, 1).unsqueeze(3).contiguous()
                                             for k in (0, 1))
        # Beyond a group's reach its hull's nearest vertex answers; groups without anchors are trusted everywhere.
        self._reaches = torch.tensor([g.reach if g.anchors is not None else float("inf") for g in self.groups],
                                     dtype=torch.float32)
        width = max([len(g.anchors) for g in self.groups if g.anchors is not None], default=1)
        self._anchors = torch.stack([_repeated(g.anchors, width) for g in self.groups])  # (G, K, 3)
        # Points on each group's surface (its hull's vertices lie on it too); a group with neither is bounded by
        # its sphere's far side, its centre plus its radius
        surfaces = [g.surface if g.surface is not None else _every_kth(g.anchors, 64) for g in self.groups]
        width = max([len(p) for p in surfaces if p is not None], default=1)
        self._surface = torch.stack([_repeated(p, width) if p is not None else
                                     torch.as_tensor(np.asarray(g.centre), dtype=torch.float32).expand(width, 3)
                                     for p, g in zip(surfaces, self.groups)]).permute(2, 0, 1).unsqueeze(3).contiguous()
        # (3, G, S, 1) in the group frames, coordinates first (see _box_distance)
        self._surface_slack = torch.tensor([0.0 if p is not None else g.radius for p, g in zip(surfaces, self.groups)],
                                           dtype=torch.float32)[:, None]
        nets = [g.net for g in self.groups]
        self._stack = StackedNetworks(nets) if batched and all(isinstance(n, ReDSDFNet) for n in nets) else None
        self._scales = None if all(g.scale == 1 for g in self.groups) else torch.tensor(
            [g.scale for g in self.groups], dtype=torch.float32)  # (G,)

    @property
    def centre(self) -> np.ndarray:
        """(3,) x_c in metres, base frame."""
        return self._centre.numpy().astype(float)

    safety_margin = LearnedField.safety_margin  # the margin its metadata records

    @property
    def part_names(self) -> tuple[str, ...]:
        """The rigid groups, by the link of each group's frame (``parts``)."""
        return tuple(g.name for g in self.groups)

    # --- the Field contract -------------------------------------------------------------------------------------

    def _query(self, x: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        distance, gradient, _ = self._compose(x, q, gradient=True)
        return distance, gradient

    def _query_distance(self, x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        return self._compose(x, q, gradient=False)[0]

    def _query_within(self, x: torch.Tensor, q: torch.Tensor, cutoff: float) -> tuple[torch.Tensor, torch.Tensor]:
        """Points whose every group's bounding sphere lies ``cutoff`` or more away get the nearest sphere's
        distance and direction, and ask no network; groups whose sphere lies beyond both the cutoff and the
        first answer are not asked either (that answer, at least the cutoff, then stands)."""
        distance, gradient, _ = self._compose(x, q, gradient=True, cutoff=cutoff)
        return distance, gradient

    def distance_with_q_gradient(self, x, q):
        """Distance (N,), gradient in x (N, 3) and gradient in q (N, dof) for one configuration q (dof,).

        d distance / d q is -(grad_x d_g) . J_g(x) of the group g holding the minimum (a weighted sum over
        groups for the smooth minimum), J_g(x) the velocity of x as a point fixed to that group: radians or
        metres per joint, in ``joint_names`` order. Same array kinds as ``distance``.
        """
        x_t, q_t, as_torch = self._prepare(x, q)
        if len(q_t) and not torch.equal(q_t, q_t[:1].expand_as(q_t)):
            raise InputError("the q-gradient takes one configuration for all points")
        distance, gradient, parts = self._compose(x_t, q_t, gradient=True)
        q_gradient = self._q_gradient(q_t[:1], *parts)
        outputs = (distance, gradient, q_gradient)
        return outputs if as_torch else tuple(t.detach().cpu().numpy() for t in outputs)

    def speed_bound(self, q, q_rate) -> float:
        """m/s: at least the speed of every point of the body, in its base frame, as its joints move at q_rate
        (dof,) rad/s or m/s from q (dof,): each group's frame's speed plus its turn rate times the farthest its
        bounding sphere reaches from the frame's origin (by a difference of 1e-3 rad, plus 10 %). What a
        controller's cutoff must grow by per second of look-ahead, so that the points it skips cannot be reached."""
        q_t = torch.as_tensor(np.asarray(q, dtype=np.float64)).reshape(1, -1)
        rate = torch.as_tensor(np.asarray(q_rate, dtype=np.float64)).reshape(1, -1)
        fastest = float(rate.abs().max()) if rate.numel() else 0.0
        if fastest == 0.0:
            return 0.0
        step = 1e-3 / fastest
        poses = self._pose_chain.forward(torch.cat([q_t, q_t + step * rate]).float())[:, self._frames].double()
        moved = (poses[1, :, :3, 3] - poses[0, :, :3, 3]).norm(dim=1) / step  # (G,) each frame's origin
        turn = poses[1, :, :3, :3] @ poses[0, :, :3, :3].transpose(1, 2)
        angle = torch.arccos(((turn.diagonal(dim1=1, dim2=2).sum(dim=1) - 1) / 2).clamp(-1, 1)) / step
        reach = self._group_centres.double().norm(dim=1) + self._group_radii.double()
        return 1.1 * float((moved + angle * reach).max())

    def _query_rate(self, x: torch.Tensor, q: torch.Tensor, q_rate: torch.Tensor, cutoff: float):
        """The rate in closed form: (d distance / d q) q_rate, the q-gradient of ``distance_with_q_gradient``."""
        distance, gradient, parts = self._compose(x, q, gradient=True, cutoff=cutoff)
        if not self.dof or len(x) == 0:
            return distance, gradient, torch.zeros_like(distance)
        return distance, gradient, self._q_gradient(q[:1], *parts) @ q_rate

    # --- composition ----------------------------------------------------------------------------------------------

    def _compose(self, x: torch.Tensor, q: torch.Tensor, gradient: bool, cutoff: float = float("inf")):
        """Distance (N,), gradient (N, 3) in the base frame, and what the q-gradient needs."""
        x_root, one_q, rotation, local, offsets, lower, coordinates_first = self._in_groups(x, q)
        offset = x_root - self._centre_root
        reach = offset.norm(dim=1)
        s = torch.sigmoid(self.config.blend_sharpness * (reach / self.radius - self.config.blend_radii))
        bound, bounding = lower.min(dim=0)
        beyond = bound >= cutoff  # answered by the nearest sphere alone
        near = (s <= _FAR) & ~beyond
        if near.any():
            group, rows = torch.nonzero(self._candidates(coordinates_first, lower, near, cutoff), as_tuple=True)
        else:  # a controller's points beyond its cutoff: no network to ask
            group = rows = torch.zeros(0, dtype=torch.long)
        distances, gradients = self._asked(group, rows, local, lower, rotation, one_q, gradient)
        links, weights = self._minimum(distances, reach)
        links = torch.where(beyond, bound, links)
        distance = (1 - s) * links + s * reach
        if not gradient:
            return distance, None, None
        link_gradient = (weights.unsqueeze(-1) * gradients).sum(dim=0)
        if beyond.any():  # the nearest sphere's outward direction (cheap: no push is made there), in the root frame
            rows = torch.nonzero(beyond).squeeze(1)
            k = bounding[rows]
            direction_local = offsets[k, rows] / offsets[k, rows].norm(dim=1, keepdim=True).clamp_min(1e-12)
            turn = rotation[0, k] if one_q else rotation[rows, k]
            link_gradient[rows] = (turn @ direction_local.unsqueeze(-1)).squeeze(-1)
        direction = offset / reach.clamp_min(1e-12).unsqueeze(1)
        ds = (s * (1 - s) * self.config.blend_sharpness / self.radius).unsqueeze(1) * direction
        total = (1 - s).unsqueeze(1) * link_gradient + s.unsqueeze(1) * direction + (reach - links).unsqueeze(1) * ds
        return distance, total @ self._base_rotation.T, (local, gradients, weights, s)

    def _query_parts(self, x: torch.Tensor, q: torch.Tensor, cutoff: float) -> tuple[torch.Tensor, torch.Tensor]:
        """Every group's own distance (G, N) and gradient (G, N, 3), base frame, where its bound from below comes
        nearer than ``cutoff`` (inf elsewhere): no far blend, no minimum, and no group left out for being farther
        than another."""
        _, one_q, rotation, local, _, lower, _ = self._in_groups(x, q)
        group, rows = torch.nonzero(lower < cutoff, as_tuple=True)  # sorted by group, as _ask takes them
        distances, gradients = self._asked(group, rows, local, lower, rotation, one_q, True)
        return distances, gradients @ self._base_rotation.T

    def _in_groups(self, x: torch.Tensor, q: torch.Tensor) -> tuple:
        """Points x (N, 3), base frame, in the chain's root frame (N, 3) and in each group's frame (G, N, 3), with
        whether all rows share one q, the groups' rotations (1 or N, G, 3, 3), the points' offsets from each group's
        sphere centre (G, N, 3), each group's bound from below (G, N) metres and the local coordinates first
        (3, G, 1, N), as ``_box_distance`` takes them."""
        x_root = (x - self._base_translation) @ self._base_rotation  # base frame -> chain root frame
        one_q = len(q) == 0 or torch.equal(q, q[:1].expand_as(q))
        poses = self._pose_chain.forward(q[:1] if one_q else q)[:, self._frames]  # (1 or N, G, 4, 4)
        rotation, translation = poses[..., :3, :3], poses[..., :3, 3]
        if one_q:
            local = (x_root[None] - translation[0, :, None]) @ rotation[0]  # (G, N, 3)
        else:
            local = torch.einsum("ngji,ngj->gni", rotation, x_root[:, None] - translation)
        offsets = local - self._group_centres[:, None]  # (G, N, 3)
        lower = offsets.norm(dim=2) - self._group_radii[:, None]  # no surface of a group is nearer than this
        coordinates_first = local.permute(2, 0, 1).unsqueeze(2).contiguous()  # (3, G, 1, N)
        if self._boxes is not None:  # nor than its nearest piece's box
            lower = torch.maximum(lower, self._box_distance(coordinates_first))
        return x_root, one_q, rotation, local, offsets, lower, coordinates_first

    def _asked(self, group: torch.Tensor, rows: torch.Tensor, local: torch.Tensor, lower: torch.Tensor,
               rotation: torch.Tensor, one_q: bool, gradient: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The distances (G, N) of the candidate pairs (group[p], rows[p]), sorted by group, inf for the others, and
        their gradients (G, N, 3) in the root frame (zero for the others) or None."""
        distances = torch.full(local.shape[:2], torch.inf)
        gradients = torch.zeros(*local.shape[:2], 3) if gradient else None
        if len(rows):
            d, g = self._ask(group, local[group, rows], gradient)
            # Outside all of a network's piece boxes the truth is at least the nearest box's distance: a network
            # reading less (a learned field far from its own data) is raised to it
            floor = lower[group, rows]
            distances[group, rows] = torch.where(floor > 0, torch.maximum(d, floor), d)
            if gradient:  # back to the root frame: grad_root = R grad_local
                turn = rotation[0, group] if one_q else rotation[rows, group]
                gradients[group, rows] = (turn @ g.unsqueeze(-1)).squeeze(-1)
        return distances, gradients

    def _ask(self, group: torch.Tensor, x: torch.Tensor, gradient: bool):
        """Distance (P,) and gradient (P, 3) or None of candidate pair p's group ``group[p]`` (sorted) at x[p] (P, 3)
        in that group's frame: its network within its reach, the nearest hull vertex beyond, mixed linearly (with
        the mix's own gradient) in between. The networks answer in one stacked pass (``StackedNetworks``) when
        every group has one, else group by group (the reference, and the only way for exact or voxel groups)."""
        # A scaled group's links are its field's scaled about its frame: d_s(x) = s d(x / s), the gradient unchanged
        scale = None if self._scales is None else self._scales[group]
        unit = x if scale is None else x / scale[:, None]
        if self._stack is not None:
            d, g = self._stack(unit, group, gradient)
        else:
            d, g = self._ask_each(group, unit, gradient)
        if scale is not None:
            d = d * scale
        offset = x - self._group_centres[group]
        gap = offset.norm(dim=1)
        reach = self._reaches[group]
        far = ((gap / reach - 0.8) / 0.2).clamp(0, 1)
        beyond = torch.nonzero(far > 0).squeeze(1)
        if len(beyond) == 0:
            return d, g
        to_anchor = x[beyond, None] - self._anchors[group[beyond]]  # (B, K, 3)
        lengths = to_anchor.norm(dim=2)
        d_anchor, nearest = lengths.min(dim=1)
        t = far[beyond]
        if gradient:
            g_anchor = to_anchor[torch.arange(len(beyond)), nearest] / d_anchor.clamp_min(1e-12).unsqueeze(1)
            dt = (offset[beyond] / gap[beyond].clamp_min(1e-12).unsqueeze(1)) / (0.2 * reach[beyond]).unsqueeze(1)
            dt = dt * ((t > 0) & (t < 1)).unsqueeze(1)
            g[beyond] = (1 - t).unsqueeze(1) * g[beyond] + t.unsqueeze(1) * g_anchor \
                + (d_anchor - d[beyond]).unsqueeze(1) * dt
        d[beyond] = (1 - t) * d[beyond] + t * d_anchor
        return d, g

    def _ask_each(self, group: torch.Tensor, x: torch.Tensor, gradient: bool):
        """The groups' own queries, one call per group asked: what the stacked pass must equal."""
        d = x.new_zeros(len(x))
        g = x.new_zeros(len(x), 3) if gradient else None
        asked, counts = torch.unique_consecutive(group, return_counts=True)
        start = 0
        for k, n in zip(asked.tolist(), counts.tolist()):
            rows, member = slice(start, start + n), self.groups[k]
            if gradient:
                d[rows], g[rows] = member.query(x[rows])
            else:
                d[rows] = member.value(x[rows]) if member.value is not None else member.query(x[rows])[0]
            start += n
        return d, g

    def _box_distance(self, local: torch.Tensor) -> torch.Tensor:
        """(G, N) distance from each point to the nearest of each group's piece boxes (0 inside one), metres, for
        points ``local`` (3, G, 1, N) in the groups' frames, coordinates first and points last (so that the sums
        and minima run over whole rows, not over short runs of three or K)."""
        outside = torch.maximum(self._box_low - local, local - self._box_high).clamp_min_(0)  # (3, G, K, N)
        return (outside * outside).sum(dim=0).amin(dim=1).sqrt_()

    def _candidates(self, local: torch.Tensor, lower: torch.Tensor, near: torch.Tensor, cutoff: float) -> torch.Tensor:
        """(G, N) bool mask of the groups to ask (branch and bound in one round): at each point to answer (``near``),
        every group whose bound from below (``lower``: its nearest piece box, or its bounding sphere) comes nearer
        than both the cutoff and the nearest surface anchor of any group, which bounds the body's distance from
        above. The anchors are a far tighter bound than any sphere's far side, and need no network, so all
        candidates go in one stacked pass. ``local``: (3, G, 1, N), as for ``_box_distance``."""
        gap = local - self._surface  # (3, G, S, N)
        best = (gap * gap).sum(dim=0).amin(dim=1).sqrt_().add_(self._surface_slack).amin(dim=0).clamp_(max=cutoff)
        # The smooth minimum weighs a group 10 k farther by exp(-10): keep those within its reach.
        return (lower <= best + 10 * self.config.smooth) & near

    def _minimum(self, distances: torch.Tensor, reach: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The (smooth) minimum over groups (N,) and each group's weight in it (G, N); rows no group was asked
        for (past the blend) get ``reach``, which the blend then ignores."""
        nobody = torch.isinf(distances).all(dim=0)
        if self.config.smooth > 0:
            k = self.config.smooth
            scaled = -distances / k
            minimum = -k * torch.logsumexp(scaled, dim=0)
            weights = torch.softmax(scaled, dim=0)
        else:
            minimum, index = distances.min(dim=0)
            weights = torch.zeros_like(distances).scatter_(0, index[None], 1.0)
        weights = torch.where(nobody[None], torch.zeros_like(weights), torch.nan_to_num(weights))
        return torch.where(nobody, reach, minimum), weights

    def _q_gradient(self, q: torch.Tensor, local: torch.Tensor, gradients: torch.Tensor, weights: torch.Tensor,
                    s: torch.Tensor) -> torch.Tensor:
        """(N, dof) d distance / d q for one configuration q (1, dof)."""
        n = local.shape[1]
        if not self.dof:
            return torch.zeros(n, 0)
        group, row = torch.nonzero(weights > 0, as_tuple=True)
        if len(row) == 0:
            return torch.zeros(n, self.dof)
        _, jacobian = self._pose_chain.point_jacobian(q.double(), self._frames[group.numpy()],
                                                      local[group, row].double())
        rate = -torch.einsum("pi,pij->pj", gradients[group, row].double(), jacobian)  # (P, dof)
        q_gradient = torch.zeros(n, self.dof, dtype=torch.float64)
        q_gradient.index_add_(0, row, weights[group, row].double().unsqueeze(1) * rate)
        return ((1 - s).double().unsqueeze(1) * q_gradient).float()

    def with_limits(self, limits: np.ndarray) -> "LinkField":
        """The same groups, refusing q outside narrower joint limits, (dof, 2) radians or metres, kept inside the
        URDF's: a caller's own choice (a fit that should stay near poses it knows). The field needs none: no group
        learned anything about q, so it answers anywhere within the URDF's limits, and a checkpoint loads with
        those whatever range its kinematics record."""
        limits = np.asarray(limits, dtype=np.float64)
        if limits.shape != (self.dof, 2):
            raise ValueError(f"limits must be ({self.dof}, 2), got {limits.shape}")
        chain = Chain.from_dict(self.chain.to_dict())
        urdf = kinematic_limits(chain)
        chain.lower, chain.upper = np.maximum(limits[:, 0], urdf[:, 0]), np.minimum(limits[:, 1], urdf[:, 1])
        metadata = json.loads(json.dumps(self.metadata))
        if "body" in metadata:
            metadata["body"]["joint_limits"] = np.stack([chain.lower, chain.upper], axis=1).tolist()
        narrowed = LinkField(chain, self.groups, self._base, self.centre, self.radius, self.body_name, self.config,
                             metadata, batched=self._stack is not None)
        narrowed.joint_limits = np.stack([chain.lower, chain.upper], axis=1)
        return narrowed

    def scaled(self, scale: float = 1.0, segments: dict[str, float] | None = None) -> "LinkField":
        """The field of the body ``scale`` times larger about its chain's root, each group named in ``segments``
        (group frame -> ratio, on top of ``scale``) that much larger again about its frame, as
        ``ArticulatedBody.scaled`` builds it: the kinematics' offsets scaled by their parents' ratios
        (``geometry.articulated.link_ratios``) and each group's answer d_r(x) = r d(x / r), its gradient unchanged.
        Uniform scaling is exact (d_s(x, q) = s d(x / s, q)); so is a group's own ratio, but a real person's
        longer thigh is not a larger one, so per-segment ratios are the nearest this field can come."""
        from dataclasses import replace

        from redsdf.geometry.articulated import link_ratios

        frames = [g.name for g in self.groups]
        ratios = link_ratios(self.chain, list(dict.fromkeys(frames)), scale, segments)
        chain = self.chain.scaled(ratios)
        groups = [replace(g, centre=np.asarray(g.centre) * r, radius=g.radius * r, reach=g.reach * r,
                          anchors=_times(g.anchors, r), surface=_times(g.surface, r), boxes=_times(g.boxes, r),
                          scale=g.scale * r) for g, r in ((g, ratios[g.name]) for g in self.groups)]
        largest = max(ratios[f] for f in frames)
        root = self._base[:3, 3]
        centre = root + scale * (self.centre - root)  # x_c and R of the body about the chain's root
        metadata = json.loads(json.dumps(self.metadata))
        if "body" in metadata:  # the body it now answers for: its spec rebuilds it (ArticulatedBody.scaled)
            body = metadata["body"]
            spec = body.get("spec", {})
            spec["scale"] = spec.get("scale", 1.0) * scale
            merged = dict(map(tuple, spec.get("segments", [])))
            for name, ratio in (segments or {}).items():
                merged[name] = merged.get(name, 1.0) * ratio
            spec["segments"] = [list(item) for item in merged.items()]
            body.update(spec=spec, fingerprint=None, centre=centre.tolist(), radius=self.radius * largest)
        return LinkField(chain, groups, self._base, centre, self.radius * largest, self.body_name, self.config,
                         metadata, batched=self._stack is not None)

    # --- building and checkpoints ---------------------------------------------------------------------------------

    @classmethod
    def from_body(cls, body, queries: dict[str, LinkQuery] | None = None, config: CompositionConfig | None = None,
                  metadata: dict | None = None) -> "LinkField":
        """The body's groups with the given fields (by group frame name), or with their exact distances when
        ``queries`` is None: the ground truth composed the same way, which tests the composition."""
        from redsdf.geometry.bodies import piece_boxes
        from redsdf.data.surface import surface_anchors

        groups = []
        for group in body.rigid_groups():
            query = queries[group.frame] if queries is not None else _exact_query(group.body)
            groups.append(LinkGroup(group.frame, group.body.centre, group.body.radius, query,
                                    surface=torch.from_numpy(surface_anchors(group.body)),
                                    boxes=torch.from_numpy(piece_boxes(group.body))))
        return cls(body.chain, groups, body.base, body.centre, body.radius, body.name, config, metadata)

    def save(self, directory: str | os.PathLike, extra: dict | None = None) -> Path:
        """``directory``/model.safetensors (every group's weights, keys ``groups.K.``) and model.json (kinematics,
        groups, composition, body); written under temporary names and renamed, metadata last."""
        from redsdf.model import files

        if any(g.net is None for g in self.groups):
            raise ValueError("only groups with learned networks can be saved")
        if self._scales is not None:
            raise ValueError("a scaled field is a view: save the field it was scaled from, and scale it on loading")
        groups = [{"frame": g.name, "label": g.label or g.name, "centre": np.asarray(g.centre).tolist(), "radius": g.radius,
                   "reach": None if np.isinf(g.reach) else g.reach, "architecture": g.net.config.to_dict()}
                  for g in self.groups]
        carried = {k: v for k, v in self.metadata.items() if k not in ("architecture", "kinematics", "kind")}
        metadata = {**carried, "kind": files.LINKS,
                    "architecture": {"name": files.LINKS, "composition": asdict(self.config), "groups": groups},
                    "kinematics": self.chain.to_dict(),
                    "base": self._base.tolist(),
                    "centre": self.centre.tolist(), "radius": self.radius,
                    "input": {"x": "metres, body base frame, shape (N, 3)", "joint_names": list(self.joint_names)},
                    **(extra or {})}
        state = {f"groups.{k}.{name}": value for k, g in enumerate(self.groups)
                 for name, value in g.net.state_dict().items()}
        state.update({f"anchors.{k}": g.anchors for k, g in enumerate(self.groups) if g.anchors is not None})
        state.update({f"surface.{k}": g.surface for k, g in enumerate(self.groups) if g.surface is not None})
        state.update({f"boxes.{k}": g.boxes for k, g in enumerate(self.groups) if g.boxes is not None})
        self.metadata = files.kept_metadata(files.write(directory, state, metadata))
        return Path(directory)



def from_networks(chain: Chain, nets: list, names: list[str], base, centre, radius: float, body_name: str,
                  config: CompositionConfig | None = None, metadata: dict | None = None,
                  anchors: list | None = None, reaches: list[float] | None = None, labels: list[str] | None = None,
                  surfaces: list | None = None, boxes: list | None = None, batched: bool = True) -> LinkField:
    """A LinkField whose groups are static ReDSDF networks (``nets[k]`` in the frame of link ``names[k]``; several
    may share a frame, each named by ``labels[k]``), answered by the stacked pass (or each by its fused query with
    ``batched`` False); each network's x_c and length scale are its bounding sphere. With ``anchors`` ((K, 3) hull
    vertices per network) and ``reaches`` (metres), the hull answers beyond each reach; ``surfaces`` ((S, 3)
    points on each network's surface) bound the distance from above for pruning, ``boxes`` ((K, 2, 3) corners of
    each of its pieces' boxes) from below."""
    from redsdf.model.fast import FastQuery

    groups = []
    for k, (net, name) in enumerate(zip(nets, names)):
        fast = FastQuery(net.eval())
        far = {} if anchors is None else {"anchors": torch.as_tensor(anchors[k], dtype=torch.float32),
                                          "reach": float(reaches[k])}
        surface = None if surfaces is None else torch.as_tensor(surfaces[k], dtype=torch.float32)
        groups.append(LinkGroup(name, net.centre.detach().cpu().numpy().astype(float), float(net.length),
                                query=fast, value=fast.value, net=net, label=labels[k] if labels else "",
                                surface=surface, boxes=None if boxes is None else torch.as_tensor(
                                    boxes[k], dtype=torch.float32), **far))
    return LinkField(chain, groups, base, centre, radius, body_name, config, metadata, batched=batched)


def load(directory: Path, metadata: dict) -> LinkField:
    """The LinkField of a per-link checkpoint whose model.json is ``metadata``; CheckpointError if incomplete."""
    from redsdf.errors import CheckpointError
    from redsdf.model import files
    from redsdf.model.redsdf import ReDSDFConfig

    try:
        architecture = metadata["architecture"]
        chain = Chain.from_dict(metadata["kinematics"])
        configs = [ReDSDFConfig(**g["architecture"]) for g in architecture["groups"]]
        names = [g["frame"] for g in architecture["groups"]]
        labels = [g.get("label", g["frame"]) for g in architecture["groups"]]
        reaches = [g.get("reach") for g in architecture["groups"]]
        composition = CompositionConfig(**architecture["composition"])
        base, centre, radius = metadata["base"], metadata["centre"], float(metadata["radius"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"per-link checkpoint metadata is incomplete or invalid: {directory}: {exc}") from None
    state = files.read_weights(directory)
    nets = []
    for k, config in enumerate(configs):
        net = ReDSDFNet(config, dof=0)
        prefix = f"groups.{k}."
        try:
            net.load_state_dict({key[len(prefix):]: v for key, v in state.items() if key.startswith(prefix)})
        except RuntimeError as exc:
            raise CheckpointError(f"checkpoint weights do not match group {k} ({names[k]}): {directory}") from None
        nets.append(net)
    kept = files.kept_metadata(metadata)
    anchors = [state.get(f"anchors.{k}") for k in range(len(nets))]
    far = {} if any(a is None or r is None for a, r in zip(anchors, reaches)) else {"anchors": anchors,
                                                                                     "reaches": reaches}
    surfaces = [state.get(f"surface.{k}") for k in range(len(nets))]
    boxes = [state.get(f"boxes.{k}") for k in range(len(nets))]
    return from_networks(chain, nets, names, base, centre, radius, metadata.get("body", {}).get("name", ""),
                         composition, kept, labels=labels,
                         surfaces=None if any(p is None for p in surfaces) else surfaces,
                         boxes=None if any(b is None for b in boxes) else boxes, **far)


def kinematic_limits(chain: Chain) -> np.ndarray:
    """(dof, 2) lower and upper limits of ``chain``'s joints as its URDF gives them (radians or metres), not the
    narrower range its ``lower`` and ``upper`` may have been set to for sampling."""
    return np.array([[chain.joints[n].lower, chain.joints[n].upper] for n in chain.joint_names], dtype=np.float64)


def _frames_chain(chain: Chain, frames: list[str]) -> Chain:
    """The part of ``chain`` that carries ``frames``, with the same q: the chain itself where that part would
    drop a joint of q (or hold no joint at all)."""
    part = chain.restricted(sorted(set(frames), key=chain.link_index.get))
    return part if part.joint_names == chain.joint_names and part.joints else chain


def _times(points: torch.Tensor | None, ratio: float) -> torch.Tensor | None:
    """Group-frame points (or box corners) of a group scaled by ``ratio`` about its frame; None stays None."""
    return None if points is None else points * ratio


def _every_kth(points: torch.Tensor | None, most: int) -> torch.Tensor | None:
    """At most about ``most`` of ``points`` (every k-th): any subset of surface points still bounds from above."""
    return None if points is None else points[::max(1, -(-len(points) // most))]


def _repeated(items: torch.Tensor | None, count: int) -> torch.Tensor:
    """(count, ...) anchors or boxes padded by repeating the first (which leaves every nearest one as it was);
    zeros for a group without anchors, which is never asked for them (its reach is infinite)."""
    if items is None:
        return torch.zeros(count, 3)
    return torch.cat([items, items[:1].expand(count - len(items), *items.shape[1:])])


def _sphere_box(group: LinkGroup) -> torch.Tensor:
    """(1, 2, 3) the box around a group's bounding sphere: a bound no tighter than the sphere's."""
    centre = torch.as_tensor(np.asarray(group.centre), dtype=torch.float32)
    return torch.stack([centre - group.radius, centre + group.radius])[None]


def _exact_query(body) -> LinkQuery:
    """A group's exact distance (float64 Open3D) as a LinkQuery."""
    from redsdf.geometry.exact import ExactDistance

    exact = ExactDistance(body)

    def query(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        d, g = exact(x.double().numpy())
        return torch.from_numpy(d).float(), torch.from_numpy(g).float()

    return query
