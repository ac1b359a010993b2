"""The ReDSDF training loss (paper eq. 4) as pure functions of the network's output and the batch."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from redsdf.model.field import FieldOutput

_EPS = 1e-12


NORMAL_LOSSES = ("signed", "paper")


@dataclass
class LossConfig:
    """Weights and choices of the terms of eq. 4 (III-A); where they depart from the paper, the line says why."""

    gamma: float = 0.02  # weight of the rho penalty (eq. 4: gamma rho^2; in body units (rho - rho_low)^2, see
    # ReDSDFNet.blend). The authors' code used a linear gamma * rho instead
    normal_weight: float = 0.01  # weight of the normal term. Eq. 4 weighs it 1, next to squared metres: a 1
    # degree misalignment then costs as much as a 2 cm distance error, and the distance term is drowned.
    # Measured on the table (225 steps of 4096 rows, same data): validation MAE 68 mm at 1, 9.9 mm at 0.01
    normal_loss: str = "signed"  # "paper": eq. 4's ||D n||^2 + ||N grad d||^2, blind to the gradient's sign and
    # lower for a flatter field (||N grad d||^2 shrinks with |grad d|); "signed": ||grad d - n||^2, zero only
    # where the gradient is the outward unit normal, so it also asks for |grad d| = 1 (see docs/training.md)
    normal_share: float = 0.25  # share of each batch's rows that carry the normal term; the others skip the
    # double backward it needs. A quarter gives 1.5 times the steps in the same time; table, 256 wide, 5 minutes:
    # 2.32 mm within 3 cm against 3.29 mm with every row (docs/training.md)
    eikonal_weight: float = 0.0  # weight of (|grad d| - 1)^2 on the rows that carry the normal term
    use_point_weights: bool = True  # w = M / M_s on the distance term (III-A); False: every row weighs 1
    distance_floor: float | None = None  # None: eq. 4's squared error. A number f: the error relative to
    # |target| + f r, squared (r the body's radius, bound from the network by ``bind_loss``), so that a row 1 m
    # away weighs its error as little as the distance makes it matter, and near rows are not drowned by far ones
    distance_norm: str = "squared"  # "squared": eq. 4's; "absolute": |error|, which weighs small errors more
    # (what DeepSDF's loss does, without its clamp)
    length: float = 1.0  # metres: the network's length scale r, set by ``bind_loss``

    def __post_init__(self) -> None:
        if self.distance_floor is not None and not self.distance_floor > 0:
            raise ValueError(f"distance_floor must be positive (bounding radii) or None, got {self.distance_floor}")
        if self.distance_norm not in ("squared", "absolute"):
            raise ValueError(f"distance_norm must be 'squared' or 'absolute', got '{self.distance_norm}'")
        if self.normal_loss not in NORMAL_LOSSES:
            raise ValueError(f"normal_loss must be one of {', '.join(NORMAL_LOSSES)}, got '{self.normal_loss}'")
        if not 0 <= self.normal_share <= 1:
            raise ValueError(f"normal_share must be in [0, 1], got {self.normal_share}")
        if min(self.gamma, self.normal_weight, self.eikonal_weight) < 0:
            raise ValueError("loss weights must be >= 0")

    @property
    def gradient_share(self) -> float:
        """Share of a batch's rows whose gradient the loss needs (0: a distance-only step, no double backward)."""
        return self.normal_share if self.normal_weight > 0 or self.eikonal_weight > 0 else 0.0

    def to_dict(self) -> dict:
        return asdict(self)


def tangent_part(v: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """(I - u u^T) v row by row for unit u (N, 3): the projection of v onto the plane normal to u.

    Written as an explicit projection so that it passes gradient to both u and v. The authors built
    this null space with ``torch.svd(..., some=False)[..., 1:]``, whose backward ignores those columns:
    their normal terms had zero gradient and trained nothing.
    """
    return v - (u * v).sum(dim=1, keepdim=True) * u


def normal_terms(gradient: torch.Tensor, normal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-row ||D n||^2 (data normal off the field's tangent plane) and ||N grad d||^2 (field gradient off
    the normal line), both (N,). D = null(grad d), N = null(n) (eq. 4)."""
    unit_gradient = gradient / torch.sqrt((gradient * gradient).sum(dim=1, keepdim=True) + _EPS)
    normal_off_tangent = tangent_part(normal, unit_gradient).square().sum(dim=1)
    gradient_off_normal = tangent_part(gradient, normal).square().sum(dim=1)
    return normal_off_tangent, gradient_off_normal


def redsdf_loss(out: FieldOutput, target: torch.Tensor, normal: torch.Tensor, weight: torch.Tensor,
                config: LossConfig) -> dict[str, torch.Tensor]:
    """Eq. 4, averaged over the batch (the paper sums; the mean only rescales the learning rate).

    Args:
        out: the network's output for the batch (distance (N,), gradient (G, 3) of the first G rows, the rho
            penalty (N,)).
        target: (N,) target signed distances, metres.
        normal: (N, 3) unit data normals.
        weight: (N,) point weights M / M_s.
    Returns:
        the terms and their weighted sum under ``total``; the normal and eikonal terms are means over the G rows.
    """
    w = weight if config.use_point_weights else torch.ones_like(weight)
    error = target - out.distance
    if config.distance_floor is not None:
        error = error / (target.abs() + config.distance_floor * config.length)
    distance = (w * (error.square() if config.distance_norm == "squared" else error.abs())).mean()
    total = distance
    terms = {"distance": distance}
    rows = len(out.gradient)
    if rows and config.normal_weight > 0:
        terms["normal"] = normal_term(out.gradient, normal[:rows], config.normal_loss).mean()
        total = total + config.normal_weight * terms["normal"]
    if rows and config.eikonal_weight > 0:
        terms["eikonal"] = (torch.linalg.vector_norm(out.gradient, dim=1) - 1).square().mean()
        total = total + config.eikonal_weight * terms["eikonal"]
    if out.rho_penalty is not None:
        terms["rho"] = out.rho_penalty.mean()
        total = total + config.gamma * terms["rho"]
    return {"total": total, **terms}


def normal_term(gradient: torch.Tensor, normal: torch.Tensor, kind: str = "signed") -> torch.Tensor:
    """(G,) per-row normal term: ``signed`` ||grad d - n||^2, or ``paper`` ||D n||^2 + ||N grad d||^2 (eq. 4).

    gradient (G, 3) of the field, normal (G, 3) unit outward data normals.
    """
    if kind == "signed":
        return (gradient - normal).square().sum(dim=1)
    normal_off_tangent, gradient_off_normal = normal_terms(gradient, normal)
    return normal_off_tangent + gradient_off_normal


@dataclass
class DeepSDFLossConfig:
    """DeepSDF's clamped L1 loss (DeepSDF §4.1)."""

    delta: float = 0.1  # clamp distance delta in unit-sphere units (§4.1: delta = 0.1)
    length: float = 1.0  # the network's length scale in metres (``float(net.length)``, the body's radius). The
    # loss divides distances by it and clamps in the paper's normalised units, so that delta keeps its meaning
    # for a body of any size and the loss is in the paper's units

    def __post_init__(self) -> None:
        if not self.delta > 0 or not self.length > 0:
            raise ValueError(f"delta and length must be positive, got delta={self.delta}, length={self.length}")

    gradient_share = 0.0  # DeepSDF's loss reads no gradient: its steps skip the backward pass for it

    def to_dict(self) -> dict:
        return asdict(self)


def deepsdf_loss(out: FieldOutput, target: torch.Tensor, normal: torch.Tensor, weight: torch.Tensor,
                 config: DeepSDFLossConfig) -> dict[str, torch.Tensor]:
    """|clamp(f, delta) - clamp(s, delta)| averaged over the batch, in unit-sphere units (DeepSDF §4.1).

    Args:
        out: the network's output (distance (N,) metres).
        target: (N,) target signed distances, metres.
        normal: (N, 3) unused: DeepSDF has no normal term; taken so every loss is called alike.
        weight: (N,) row weights multiplying the term (``deepsdf_samples`` gives ones, the paper's loss).
    Returns:
        ``distance`` and ``total`` (the same value). Where both f and s are beyond +-delta the term and its
        gradient are zero: DeepSDF spends no capacity there, by design.
    """
    f = torch.clamp(out.distance / config.length, -config.delta, config.delta)
    s = torch.clamp(target / config.length, -config.delta, config.delta)
    distance = (weight * (f - s).abs()).mean()
    return {"total": distance, "distance": distance}


@dataclass
class ECoMaNNLossConfig:
    """ECoMaNN's losses (ECoMaNN's method) for a surface: level regression, siamese pairs, subspace alignment."""

    signed_level: bool = True  # regress h on the signed offset. ECoMaNN regresses the norm ||h|| on the
    # unsigned level (its normals come from PCA, without a global sign) and leaves the sign of h to the siamese
    # terms, so its h is a level set up to a global sign. Our normals point outwards, and the field contract
    # needs distance positive outside, so we regress the signed offset (which implies their norm term).
    # False gives theirs: (|h| - |s|)^2
    level_weight: float = 1.0  # weight of the level term (ECoMaNN weighs every term 1)
    siamese_weight: float = 1.0  # weight of the reflection and same-level terms
    alignment_weight: float = 1.0  # weight of the normal-space and tangent-space alignment terms
    gradient_floor: float = 0.1  # |grad h| below which the alignment terms fade as |grad h|^2 / floor^2 (see
    # ecomann_loss); a departure from ECoMaNN, which keeps them at full weight however small the gradient
    variance_floor: float = 1e-8  # m^2: floor on the batch variance of the targets that normalises the level
    # and siamese terms (ECoMaNN's normalised MSE), for batches that hold (almost) only surface rows

    def __post_init__(self) -> None:
        weights = (self.level_weight, self.siamese_weight, self.alignment_weight)
        if min(weights) < 0 or not self.variance_floor > 0 or not self.gradient_floor > 0:
            raise ValueError(f"loss weights must be >= 0 and the floors > 0, got weights {weights}, "
                             f"variance_floor={self.variance_floor}, gradient_floor={self.gradient_floor}")

    @property
    def gradient_share(self) -> float:
        """Share of a batch's rows whose gradient the loss needs: all of them, for the alignment terms."""
        return 1.0 if self.alignment_weight > 0 else 0.0

    def to_dict(self) -> dict:
        return asdict(self)


def _level_groups(target: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """For each row: the mean h over the batch rows of the same target level (N,), the mean h over the rows of
    the opposite level (N,), and whether the batch holds an opposite level for that row (N,) bool."""
    levels, group = torch.unique(target.detach(), return_inverse=True)  # levels ascending
    count = torch.bincount(group, minlength=len(levels)).to(h.dtype)
    mean = torch.zeros(len(levels), dtype=h.dtype, device=h.device).index_add(0, group, h) / count
    opposite = torch.searchsorted(levels, -levels).clamp_max(len(levels) - 1)
    has_opposite = levels[opposite] == -levels
    return mean[group], mean[opposite][group], has_opposite[group]


def ecomann_loss(out: FieldOutput, target: torch.Tensor, normal: torch.Tensor, weight: torch.Tensor,
                 config: ECoMaNNLossConfig) -> dict[str, torch.Tensor]:
    """ECoMaNN's training loss (its method's losses) for a codimension-1 constraint h, averaged over the batch.

    - ``level``: (h - s)^2, or their (|h| - |s|)^2 with ``signed_level=False``, weighted by the rows' weights.
    - ``reflection``: h(x + a) = -h(x - a) (their reflection pairs): each row against the mean h of the rows
      at the opposite level. ``same_level``: h equal over rows of the same level vector (their same-level
      pairs): each row against its level's mean. ECoMaNN draws these pairs per base point at data time; the
      loss sees rows only (the same signature as ``redsdf_loss``), so we pair by level within the batch, which
      ``ecomann_samples``' discrete levels allow; for continuous targets both terms vanish. Their third
      siamese term (normalised h constant along the augmentation) is constant for scalar h, h / |h| = +-1,
      with zero gradient, so it is left out.
      Level and siamese terms are divided by the batch variance of the targets (their normalised MSE).
    - ``normal_space``: the row space of the Jacobian (here the unit gradient g) against the data normal space
      n: ||(I - g g^T) n||^2 + ||(I - n n^T) g||^2. ``tangent_space``: its null space against the data's tangent
      space: ||n n^T (I - g g^T)||_F^2 + ||g g^T (I - n n^T)||_F^2. Both are sign-agnostic, like theirs; for
      codimension 1 all four pieces equal sin^2 of the angle between g and n; each is averaged over the entries
      of its error matrix as in the authors' code (so the four sum to sin^2 once), and all fade below
      ``gradient_floor``. The authors took the null spaces from ``torch.svd(..., some=False)``, whose backward
      ignores those columns; built from projectors, every piece passes gradient.

    Args:
        out: the network's output (distance = h (N,) metres, gradient (N, 3)).
        target: (N,) signed offsets, metres (0 on the surface).
        normal: (N, 3) unit normals of the rows' base points.
        weight: (N,) row weights (ones from ``ecomann_samples``).
    Returns:
        the terms and their weighted sum under ``total``.
    """
    h = out.distance
    w = weight
    variance = (w * (target - (w * target).sum() / w.sum()).square()).sum() / w.sum()
    scale = variance.detach().clamp_min(config.variance_floor)
    if config.signed_level:
        level = (w * (h - target).square()).mean() / scale
    else:
        level = (w * (h.abs() - target.abs()).square()).mean() / scale
    same_mean, opposite_mean, has_opposite = _level_groups(target, h)
    reflection = (w * has_opposite * (h + opposite_mean).square()).mean() / scale
    same_level = (w * (h - same_mean).square()).mean() / scale
    squared_norm = (out.gradient * out.gradient).sum(dim=1)
    g = out.gradient / torch.sqrt(squared_norm + _EPS)[:, None]
    # The row space of a vanishing Jacobian is undefined; the authors' SVD returns an arbitrary basis there and
    # the pieces keep full weight. Here they fade as |grad h|^2 / floor^2 below the floor instead: otherwise a
    # signed h that starts with a flat, inward-pointing gradient is trapped, since turning g from -n to n
    # costs sin^2 = 1 on the way (measured on the sphere: 2 of 4 seeds stuck with |h| ~ 5 mm everywhere).
    fade = (squared_norm / config.gradient_floor ** 2).clamp_max(1.0)
    # Each piece is averaged over the entries of its error matrix, as the authors' code does (3x1 where a normal
    # vector is projected, 3x2 where a tangent basis is), so that the four together weigh sin^2 of the angle
    # between g and n once.
    # Row space of the Jacobian (g) against the data normal space (n), as vectors off each other's span:
    normal_space = (fade * (tangent_part(normal, g).square().sum(dim=1) / 3
                            + tangent_part(g, normal).square().sum(dim=1) / 3)).mean()
    # Null space of the Jacobian (I - g g^T) against the data tangent space (I - n n^T), as products of projectors
    # with the complementary ones: ||n n^T (I - g g^T)||_F^2 + ||g g^T (I - n n^T)||_F^2.
    eye = torch.eye(3, dtype=g.dtype, device=g.device)
    normal_projector = normal[:, :, None] * normal[:, None, :]  # (N, 3, 3)
    gradient_projector = g[:, :, None] * g[:, None, :]
    tangent_space = (fade * ((normal_projector @ (eye - gradient_projector)).square().sum(dim=(1, 2)) / 6
                             + (gradient_projector @ (eye - normal_projector)).square().sum(dim=(1, 2)) / 6)).mean()
    total = (config.level_weight * level + config.siamese_weight * (reflection + same_level)
             + config.alignment_weight * (normal_space + tangent_space))
    return {"total": total, "level": level, "reflection": reflection, "same_level": same_level,
            "normal_space": normal_space, "tangent_space": tangent_space}
