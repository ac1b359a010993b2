"""The stacked pass: every static ReDSDF of a per-link model evaluated at once, value and gradient, no autograd.

A per-link query (``LinkField``) asks, at each point, the networks whose bounding sphere could hold the nearest
surface: a list of candidate (point, network) pairs. Asking network after network costs one full fused query
(``FastQuery``: about fifty tensor operations) per network asked, whatever its rows; on a 132-point control query
that fixed cost, not the arithmetic, was most of the time. Here the networks' weights are stacked once, zero-padded
to the widest (a zero hidden unit stays zero through ReLU and passes no gradient, so padding changes no answer),
and the candidate pairs of one query are laid out as a (B, M, 3) batch, B the networks asked and M the most pairs
any of them has. Every layer is then one batched product (``torch.baddbmm``) over all pairs, forward and
backward, with the formulas of ``redsdf.model.fast`` (its module docstring derives them):

    forward   h_1 = relu(x W_1x^T + b_1),  h_k = relu(h_{k-1} W_k^T + b_k),  f = L (w_f . h_K + b_f) + prior
    branch    (a, b) = V2 relu(V1 h_B + c1) + c2;   d = (1 - s) f + s r   (eq. 1-2)
    backward  e_K = (1 - s) L w_f,  e_{k-1} = (m_k * e_k) W_k,  dd/dx = (m_1 * e_1) W_1x + c_r (x - x_c) / r

Cost per candidate pair, hidden width w and K layers: (K - 1) w^2 multiply-adds forward and as many backward
(2 (K - 1) w^2 FLOPs each way), plus (3 + 32 + 1) w each way for the first layer, the branch and f. For the 128 x 5
networks of the shipped TIAGo++ model that is 0.28 MFLOP per pair with the gradient, 0.14 without
(``flops_per_pair``); the 256 x 5 single network costs 1.1 MFLOP per point. Padding adds the pairs the largest
network has over the others' (``padding``, and ``counts`` over all passes); the number of candidates per point is
set by the pruning (``LinkField._candidates``), measured on control states by benchmarks/bench_wbc_step.py.
"""

from __future__ import annotations

import torch
from torch import Tensor

from redsdf.model.fast import _folded_weights
from redsdf.model.redsdf import ReDSDFNet

_SAME = ("layers", "branch", "branch_from", "blend", "radial_prior", "alpha_offset", "rho_low", "rho_high")


def _padded(t: Tensor, shape: tuple[int, ...]) -> Tensor:
    """t zero-padded at the end of each dimension to ``shape``."""
    out = torch.zeros(shape, dtype=torch.float32)
    out[tuple(slice(0, n) for n in t.shape)] = t
    return out


class StackedNetworks:
    """Static ReDSDF networks (dof 0) stacked for one batched pass over (point, network) pairs.

    Args:
        nets: the networks, in the order pairs name them; widths may differ, everything else in ``_SAME`` may not.
    The weights are copied once (a snapshot; rebuild after more training). Not thread-safe.
    """

    def __init__(self, nets: list[ReDSDFNet]):
        if not nets:
            raise ValueError("StackedNetworks needs at least one network")
        first = nets[0].config
        for net in nets:
            if not isinstance(net, ReDSDFNet) or net.dof != 0:
                raise ValueError("StackedNetworks takes static ReDSDF networks (dof 0)")
            different = [k for k in _SAME if getattr(net.config, k) != getattr(first, k)]
            if different:
                raise ValueError(f"networks to stack differ in {', '.join(different)}")
        self.count, self.layers = len(nets), first.layers
        self.branch_from, self.blend, self.radial_prior = first.branch_from, first.blend, first.radial_prior
        self.alpha_offset, self.rho_low = float(first.alpha_offset), float(first.rho_low)
        self.rho_span = float(first.rho_high - first.rho_low)
        self.width = width = max(net.config.hidden for net in nets)
        self.widths = [net.config.hidden for net in nets]
        branch = first.branch
        folded = [_folded_weights(net) for net in nets]

        def stack(key: str, shape: tuple[int, ...], transpose: bool = False) -> Tensor:
            return torch.stack([_padded(w[key].t() if transpose else w[key], shape) for w in folded]).contiguous()

        self.first_t = stack("first_x", (3, width), transpose=True)  # (G, 3, w)
        self.first = self.first_t.transpose(1, 2).contiguous()  # (G, w, 3)
        self.first_b = stack("first_b", (width,)).unsqueeze(1)  # (G, 1, w)
        # Each hidden matrix twice, (in, out) for the forward product and (out, in) for the backward one, so that
        # both are plain row-major batched products.
        self.hidden_t = [torch.stack([_padded(net.hidden[k].weight.detach().t(), (width, width)) for net in nets])
                         for k in range(1, self.layers)]
        self.hidden = [m.transpose(1, 2).contiguous() for m in self.hidden_t]
        self.hidden_b = [torch.stack([_padded(net.hidden[k].bias.detach(), (width,)) for net in nets]).unsqueeze(1)
                         for k in range(1, self.layers)]
        self.f_w = stack("f_w", (width,)).unsqueeze(2)  # (G, w, 1): L w_f
        self.f_b = stack("f_b", (1,))  # (G, 1)
        self.f_w_row = self.f_w.transpose(1, 2).contiguous()  # (G, 1, w)
        self.branch_in_t = stack("branch_in", (width, branch), transpose=True)  # (G, w, 32)
        self.branch_in = self.branch_in_t.transpose(1, 2).contiguous()  # (G, 32, w)
        self.branch_in_b = stack("branch_in_b", (branch,)).unsqueeze(1)  # (G, 1, 32)
        self.branch_out_t = stack("branch_out", (branch, 2), transpose=True)  # (G, 32, 2)
        self.branch_out = self.branch_out_t.transpose(1, 2).contiguous()  # (G, 2, 32)
        self.branch_out_b = stack("branch_out_b", (2,)).unsqueeze(1)  # (G, 1, 2)
        self.centres = torch.stack([w["centre"] for w in folded]).unsqueeze(1)  # (G, 1, 3) metres
        self.prior_lengths = torch.tensor([[float(net.length)] for net in nets])  # (G, 1) metres
        self.blend_scales = torch.tensor([[float(net.blend_scale)] for net in nets])  # (G, 1) metres per unit of rho
        self.padding = 0.0  # share of the last pass's rows that were padding
        self.counts = {"passes": 0, "pairs": 0, "rows": 0}  # totals over every pass, for benchmarks
        self._gathered: dict[tuple, dict[int, Tensor]] = {}  # the stacked tensors of recent sets of networks

    def flops_per_pair(self, gradient: bool = True) -> int:
        """FLOPs of one candidate pair at the stacked width (module docstring)."""
        w, k = self.width, self.layers
        one_way = 2 * (k - 1) * w * w + 2 * (3 + 32 + 1) * w
        return one_way * (2 if gradient else 1)

    def __call__(self, x: Tensor, nets: Tensor, gradient: bool = True) -> tuple[Tensor, Tensor | None]:
        """Distance (P,) metres and gradient (P, 3) (None without ``gradient``) of pair p's network nets[p] at
        its point x[p] (P, 3), metres in that network's frame. ``nets`` (P,) int64 must be sorted (as
        ``torch.nonzero`` over a (networks, points) mask gives them)."""
        if len(x) == 0:
            return x.new_zeros(0), (x.new_zeros(0, 3) if gradient else None)
        counts = torch.bincount(nets, minlength=self.count)
        asked = torch.nonzero(counts).squeeze(1)
        lookup = torch.cumsum(counts > 0, 0) - 1  # network -> its batch entry
        slot = lookup[nets]  # (P,)
        rank = torch.arange(len(x)) - (torch.cumsum(counts, 0) - counts)[nets]  # (P,) the pair's row in its entry
        batches, rows = len(asked), int(counts.max())
        self.padding = 1 - len(x) / (batches * rows)
        self.counts["passes"] += 1
        self.counts["pairs"] += len(x)
        self.counts["rows"] += batches * rows
        batch = x.new_zeros(batches, rows, 3)
        batch[slot, rank] = x
        take = self._taker(asked)
        # Everything per pair is computed in the padded (B, M) layout and gathered once at the end: fewer small
        # operations than gathering and scattering between the layers and the blend
        diff = batch - take(self.centres)  # (B, M, 3)
        radius = torch.linalg.vector_norm(diff, dim=2)  # (B, M)
        prior_length = take(self.prior_lengths)  # (B, 1)
        prior = torch.sqrt(radius * radius + prior_length * prior_length)
        hidden = self._forward(batch, take)
        f = torch.baddbmm(take(self.f_b).unsqueeze(2), hidden[-1], take(self.f_w)).squeeze(2)  # (B, M)
        if self.radial_prior:
            f = f + prior
        if not self.blend:
            if not gradient:
                return f[slot, rank], None
            seed = take(self.f_w_row).expand(-1, rows, -1).clone()
            grad = self._backward(hidden, seed, None, take)
            if self.radial_prior:
                grad = grad + diff / prior.unsqueeze(2)
            return f[slot, rank], grad[slot, rank]
        u = torch.baddbmm(take(self.branch_in_b), hidden[self.branch_from - 1], take(self.branch_in_t)).relu_()
        ab = torch.baddbmm(take(self.branch_out_b), u, take(self.branch_out_t))  # (B, M, 2)
        scale = take(self.blend_scales)  # (B, 1)
        sig = torch.sigmoid(ab)
        alpha = torch.nn.functional.softplus(ab[..., 0]).add_(self.alpha_offset)
        gap = torch.sub(radius / scale - self.rho_low, sig[..., 1], alpha=self.rho_span)  # r / S - rho
        s = torch.sigmoid(alpha * gap)
        keep = 1 - s
        d = torch.addcmul(s * radius, keep, f)  # (1 - s) f + s r
        if not gradient:
            return d[slot, rank], None
        g = (radius - f).mul_(s).mul_(keep)  # (r - f) times sigmoid's derivative
        c_radial = torch.addcmul(s, g, alpha / scale)
        if self.radial_prior:  # (1 - s) (x - x_c) / prior, f's own radial term
            c_radial = c_radial.addcmul_(keep, radius / prior)
        sig_rho = sig[..., 1]
        c_branch = torch.stack((g * gap * sig[..., 0], -self.rho_span * g * alpha * sig_rho * (1 - sig_rho)), dim=2)
        seed = keep.unsqueeze(2) * take(self.f_w_row)  # (B, M, w): dd/dh_K = (1 - s) L w_f
        grad = self._backward(hidden, seed, (u, c_branch), take)
        grad = grad.addcmul_(diff, (c_radial / radius.clamp_min(1e-30)).unsqueeze(2))
        return d[slot, rank], grad[slot, rank]

    def _taker(self, asked: Tensor):
        """How to take the stacked tensors of the networks ``asked`` (B,): all of them as they are, one as a view,
        several by a gather each. Gathers are kept for the sets of networks asked last (a controller asks the same
        few networks step after step; at 128 wide a gather of two networks' weights cost as much as their products),
        at most twice the networks' own weights in all."""
        if len(asked) == self.count:
            return lambda t: t
        if len(asked) == 1:
            k = int(asked[0])
            return lambda t: t[k:k + 1]
        key = tuple(asked.tolist())
        store = self._gathered.pop(key, None)
        if store is None:
            store = {}
            while self._gathered and sum(map(len, self._gathered)) + len(key) > 2 * self.count:
                self._gathered.pop(next(iter(self._gathered)))  # the set asked longest ago
        self._gathered[key] = store  # now the newest

        def take(t: Tensor) -> Tensor:
            got = store.get(id(t))
            if got is None:
                got = store[id(t)] = t.index_select(0, asked)
            return got
        return take

    def _forward(self, batch: Tensor, take) -> list[Tensor]:
        """h_1 .. h_K, each (B, M, w), for the points ``batch`` (B, M, 3)."""
        h = torch.baddbmm(take(self.first_b), batch, take(self.first_t)).relu_()
        hidden = [h]
        for k in range(self.layers - 1):
            h = torch.baddbmm(take(self.hidden_b[k]), h, take(self.hidden_t[k])).relu_()
            hidden.append(h)
        return hidden

    def _backward(self, hidden: list[Tensor], seed: Tensor, branch: tuple[Tensor, Tensor] | None, take) -> Tensor:
        """(B, M, 3) gradient of the networks' part from seed = dd/dh_K (B, M, w); ``branch`` = (its ReLU output
        (B, M, 32), the weights of (da, db)/dx (B, M, 2)). ``seed`` is overwritten."""
        grad = seed
        for k in range(self.layers, 0, -1):  # grad holds dd/dh_k
            if k == self.branch_from and branch is not None:
                u, c_branch = branch
                grad_u = _relu_backward(torch.bmm(c_branch, take(self.branch_out)), u)
                grad.baddbmm_(grad_u, take(self.branch_in))
            grad = _relu_backward(grad, hidden[k - 1])  # dd/dz_k
            if k > 1:
                grad = torch.bmm(grad, take(self.hidden[k - 2]))  # dd/dh_{k-1}
        return torch.bmm(grad, take(self.first))


def _relu_backward(grad: Tensor, activation: Tensor) -> Tensor:
    """grad, zero where the ReLU output ``activation`` is 0 (ReLU's derivative, 0 at 0 as in torch), in one op."""
    return torch.ops.aten.threshold_backward(grad, activation, 0.0)
