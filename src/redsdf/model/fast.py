"""Fast distance-and-gradient queries: the ReLU network's gradient computed directly, no autograd.

``FastQuery(net)`` copies a ReDSDFNet's weights once and answers (x, q) with one forward pass that keeps
the ReLU activations and one backward pass of a single vector per point, written out by hand:

    d(x, q) = (1 - s) f + s r,   s = sigmoid(alpha (r / S - rho)),   r = ||x - x_c||        (paper eq. 1-2)
    alpha = softplus(a) + alpha_offset,   rho = rho_low + (rho_high - rho_low) sigmoid(b)

with S the blend's unit (the length scale L in body units, 1 in metres; written below for S = 1: with S the
r - rho become r / S - rho and c_r's alpha becomes alpha / S),

where f = L (w_f . h_K + b_f) reads the last hidden layer h_K (plus p = sqrt(r^2 + L^2) with ``radial_prior``,
which adds (1 - s) (x - x_c) / p to the gradient, or (x - x_c) / p without the blend), and (a, b) = V2 relu(V1 h_B + c1) + c2 read
hidden layer B = ``branch_from``. The chain rule gives

    dd/dx = (1 - s) df/dx + (r - f) ds/dx + s dr/dx
    ds/dx = s (1 - s) [(r - rho) dalpha/dx + alpha (dr/dx - drho/dx)]
    dalpha/dx = sigmoid(a) da/dx,   drho/dx = span sigmoid(b) (1 - sigmoid(b)) db/dx,   dr/dx = (x - x_c) / r

so with g = (r - f) s (1 - s) and span = rho_high - rho_low,

    dd/dx = (1 - s) df/dx + c_a da/dx + c_b db/dx + c_r (x - x_c) / r
    c_a = g (r - rho) sigmoid(a),   c_b = -g alpha span sigmoid(b) (1 - sigmoid(b)),   c_r = s + g alpha.

df/dx, da/dx and db/dx are vector-Jacobian products through the same ReLU layers, so their weighted sum is
one backward pass. With m_k = [h_k > 0] (ReLU's derivative, 0 at 0 as in torch) and e_k = dd/dh_k:

    e_K = (1 - s) L w_f                          (+ the branch term below when B = K)
    e_B += (m_u * (c_a V2[0] + c_b V2[1])) V1      (m_u the mask of the 32-unit branch layer)
    e_{k-1} = (m_k * e_k) W_k                     (k = K .. 2; one (N, width) x (width, width) matmul each)
    dd/dx = (m_1 * e_1) W_1[:, :3] + c_r (x - x_c) / r

The query is therefore two big matmuls per hidden layer after the first (forward and backward), plus
small ones for layer 1, the branch and f. The input scaling of ``normalise_inputs`` (x -> (x - x_c) / L,
q -> 2 (q - q_low) / (q_high - q_low) - 1) and f's factor L are folded into the copied weights, so they
cost nothing per call. With ``blend=False`` d = f and only the first term remains.

``DirectQuery`` is these formulas as a TorchScript-compatible module with preallocated work buffers;
``FastQuery`` runs it compiled by TorchScript (or eagerly), ``FastField`` puts it behind the Field
contract, ``export_torchscript`` writes it for a C++ controller (``torch::jit::load``) and
``CudaGraphQuery`` replays it from a CUDA graph. All copy the weights once, as a snapshot: rebuild them
when the network's weights change. The network's autograd path stays the reference (tests/test_fast.py).
"""

import os
import warnings
from pathlib import Path
from typing import List, Optional, Tuple

import torch
from torch import Tensor

from redsdf.atomic import atomic_path
from redsdf.errors import InputError
from redsdf.model.field import LearnedField
from redsdf.model.redsdf import ReDSDFNet


def _relu_backward(grad: Tensor, activation: Tensor, out: Tensor) -> Tensor:
    """``out`` (N, w) = grad (N, w), zero where the ReLU output ``activation`` (N, w) is 0: relu's own backward."""
    return torch.ops.aten.threshold_backward(grad, activation, 0.0, grad_input=out)


def _blend(f: Tensor, ab: Tensor, radius: Tensor, alpha_offset: float, rho_low: float,
           rho_span: float, scale: float) -> Tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Distance d (N,) and what its gradient needs: s, alpha, r / S - rho (N,) and sigmoid(a, b) (N, 2).

    f (N,) metres, ab (N, 2) raw alpha and rho outputs of the branch, radius (N,) = ||x - x_c|| metres,
    scale S metres per unit of rho. Written in few operations: at 132 points each costs about as much in
    dispatch as in arithmetic.
    """
    sig = torch.sigmoid(ab)  # (N, 2): softplus'(a), and the sigmoid of rho
    alpha = torch.nn.functional.softplus(ab[:, 0]).add_(alpha_offset)
    gap = torch.sub(radius / scale - rho_low, sig[:, 1], alpha=rho_span)  # r / S - rho
    s = torch.sigmoid(alpha * gap)
    d = torch.addcmul(s * radius, 1 - s, f)  # (1 - s) f + s r
    return d, s, alpha, gap, sig


def _blend_coefficients(f: Tensor, radius: Tensor, s: Tensor, alpha: Tensor, gap: Tensor, sig: Tensor,
                        rho_span: float, scale: float) -> Tuple[Tensor, Tensor, Tensor]:
    """Per-point weights of the backward pass: on df/dx (N,), on (x - x_c)/r (N,), and on (da, db)/dx (N, 2)."""
    keep = 1 - s
    g = (radius - f).mul_(s).mul_(keep)  # (r - f) times sigmoid's derivative
    g_alpha = g * alpha
    sig_rho = sig[:, 1]
    c_alpha = torch.mul(g, gap).mul_(sig[:, 0])
    c_rho = torch.addcmul(sig_rho, sig_rho, sig_rho, value=-1.0).mul_(g_alpha).mul_(-rho_span)
    return keep, g_alpha.div_(scale).add_(s), torch.stack((c_alpha, c_rho), dim=1)


def _folded_weights(net: ReDSDFNet) -> dict:
    """The network's weights with the input scaling and f's factor L folded in, float32 and contiguous.

    Folding is done in float64 so that it adds no rounding of its own beyond the final cast.
    """
    config = net.config
    first = net.hidden[0]
    w1, b1 = first.weight.detach().double(), first.bias.detach().double()
    w1x, w1q = w1[:, :3], w1[:, 3:]  # (width, 3), (width, dof)
    length = net.length.detach().double()
    if config.normalise_inputs:
        centre = net.centre.detach().double()
        q_low = net.q_low.detach().double()
        span = (net.q_high.detach().double() - q_low).clamp_min(1e-9)  # the clamp of ReDSDFNet.features
        w1x = w1x / length
        b1 = b1 - w1x @ centre + w1q @ (-2 * q_low / span - 1)
        w1q = w1q * (2 / span)
    weights = {
        "first_x": w1x, "first_q": w1q, "first_b": b1,
        "f_w": net.f_out.weight.detach().double()[0] * length, "f_b": net.f_out.bias.detach().double() * length,
        "branch_in": net.branch[0].weight.detach(), "branch_in_b": net.branch[0].bias.detach(),
        "branch_out": net.branch[2].weight.detach(), "branch_out_b": net.branch[2].bias.detach(),
        "centre": net.centre.detach(),
    }
    return {k: _copy(v) for k, v in weights.items()}


def _copy(t: Tensor) -> Tensor:
    """A detached, contiguous float32 copy of t that shares no memory with it."""
    return t.detach().to(torch.float32, copy=True).contiguous()


class DirectQuery(torch.nn.Module):
    """The direct formulas of this module as a TorchScript-compatible module: what FastQuery runs.

    The weights are copied (detached, float32, contiguous, on the network's device) at construction: a
    snapshot, to be rebuilt when the network's weights change. Work buffers for the largest N seen so
    far are kept and reused, so a call allocates only its outputs and a few (N,)-sized temporaries.
    Not thread-safe: one per thread. Inputs are checked for shape, dtype and device, not for NaN.
    ``forward(x, q)`` and ``value(x, q)`` are as FastQuery's ``__call__`` and ``value``.
    """

    hidden_t: List[Tensor]
    hidden_w: List[Tensor]
    hidden_b: List[Tensor]
    _store: List[Tensor]
    _work: List[Tensor]

    def __init__(self, net: ReDSDFNet):
        super().__init__()
        if not isinstance(net, ReDSDFNet):
            raise TypeError(f"the direct query needs a ReDSDFNet, got {type(net).__name__}")
        config = net.config
        self.dof = net.dof
        self.layers = config.layers
        self.branch_from = config.branch_from
        self.blend = config.blend
        self.branch_grad = config.blend
        self.alpha_offset = float(config.alpha_offset)
        self.rho_low = float(config.rho_low)
        self.rho_span = float(config.rho_high - config.rho_low)
        self.blend_scale = float(net.blend_scale)  # metres per unit of rho
        self.radial_prior = config.radial_prior
        self.prior_length = float(net.length)  # metres: the r of the radial prior sqrt(||x - x_c||^2 + r^2)
        w = _folded_weights(net)
        self.centre = w["centre"]  # (3,) metres
        self.first_x, self.first_x_t = w["first_x"], w["first_x"].t().contiguous()  # (width, 3), (3, width)
        self.first_q, self.first_q_t = w["first_q"], w["first_q"].t().contiguous()  # (width, dof), (dof, width)
        self.first_b = w["first_b"]
        # Each hidden matrix twice, (out, in) for the backward pass and (in, out) for the forward one, so that
        # both are plain row-major products: measured about 10% faster here than a transposed view.
        self.hidden_w = [_copy(layer.weight) for layer in net.hidden[1:]]
        self.hidden_t = [m.t().contiguous() for m in self.hidden_w]
        self.hidden_b = [_copy(layer.bias) for layer in net.hidden[1:]]
        self.f_w, self.f_b = w["f_w"], w["f_b"]  # (width,), (1,): L w_f and L b_f
        self.branch_in, self.branch_in_t = w["branch_in"], w["branch_in"].t().contiguous()  # (32, width), (width, 32)
        self.branch_in_b = w["branch_in_b"]
        self.branch_out, self.branch_out_t = w["branch_out"], w["branch_out"].t().contiguous()  # (2, 32), (32, 2)
        self.branch_out_b = w["branch_out_b"]
        width, branch = config.hidden, config.branch
        # Buffers: h_1..h_K, two for the backward pass, the branch's activation, its backward before and after
        # the mask (threshold_backward ran about 3x slower in place than into another tensor here).
        self._widths = [width] * config.layers + [width, width] + ([branch] * 3 if config.blend else [])
        self._store = []
        self._work = []
        self._capacity = -1  # below any n, so that the first call (n = 0 too) allocates
        self._rows = -1

    def forward(self, x: Tensor, q: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """Distance and its gradient with respect to x.

        Args:
            x: (N, 3) float32 query points, metres, body base frame, on the network's device.
            q: float32 configuration in the body's joint order: (dof,) for all points, (N, dof) one per
               point; None (or shape (0,)) for a static body.
        Returns:
            distance (N,) metres, positive outside, and gradient (N, 3); new tensors, safe to keep.
        """
        x, q = self._check(x, q)
        work = self._work_rows(x.shape[0])
        f = self._hidden_forward(x, q, work)
        diff = x - self.centre  # (N, 3)
        radius = torch.linalg.vector_norm(diff, dim=1)
        prior = torch.sqrt(radius * radius + self.prior_length * self.prior_length)
        if self.radial_prior:  # f = sqrt(||x - x_c||^2 + L^2) + the output: its gradient is (x - x_c) / prior
            f = f + prior
        if not self.blend:
            seed = work[self.layers].copy_(self.f_w.expand(x.shape[0], -1))  # (N, width): dd/dh_K = L w_f
            gradient = self._backward(work, seed, None).t().contiguous()
            if self.radial_prior:
                gradient = torch.addcmul(gradient, diff, (1.0 / prior).unsqueeze(1))
            return f, gradient
        d, s, alpha, gap, sig = _blend(f, self._branch_forward(work), radius, self.alpha_offset, self.rho_low,
                                       self.rho_span, self.blend_scale)
        keep, c_radial, c_branch = _blend_coefficients(f, radius, s, alpha, gap, sig, self.rho_span,
                                                       self.blend_scale)
        if self.radial_prior:  # (1 - s) (x - x_c) / prior, f's own radial term, on the (x - x_c) / r basis
            c_radial = c_radial + keep * radius / prior
        seed = torch.mul(self.f_w, keep.unsqueeze(1), out=work[self.layers])  # (N, width): (1 - s) L w_f
        gradient_t = self._backward(work, seed, c_branch if self.branch_grad else None)
        # At x = x_c exactly diff is 0 and so is this term, as torch's norm has gradient 0 there; the clamp
        # (metres, a literal because TorchScript reads no module globals) only keeps 0 / 0 away.
        radial = (c_radial / radius.clamp_min(1e-30)).unsqueeze(1)
        return d, torch.addcmul(gradient_t.t(), diff, radial, out=torch.empty_like(diff))

    @torch.jit.export
    def value(self, x: Tensor, q: Optional[Tensor] = None) -> Tensor:
        """(N,) distance in metres alone, by the forward pass only; same arguments as ``forward``."""
        x, q = self._check(x, q)
        work = self._work_rows(x.shape[0])
        f = self._hidden_forward(x, q, work)
        radius = torch.linalg.vector_norm(x - self.centre, dim=1)
        if self.radial_prior:
            f = f + torch.sqrt(radius * radius + self.prior_length * self.prior_length)
        if not self.blend:
            return f
        return _blend(f, self._branch_forward(work), radius, self.alpha_offset, self.rho_low, self.rho_span,
                      self.blend_scale)[0]

    def _check(self, x: Tensor, q: Optional[Tensor]) -> Tuple[Tensor, Tensor]:
        """x (N, 3) and q (dof,) or (N, dof), detached; raises InputError naming the shape or dtype that arrived."""
        if x.dim() != 2 or x.shape[1] != 3:
            raise InputError(f"x must have shape (N, 3), got {list(x.shape)}")
        if q is None:
            if self.dof > 0:
                raise InputError(f"q is required: expected {self.dof} joint values, shape ({self.dof},) or "
                                 f"(N, {self.dof})")
            q = x.new_zeros(0)
        if q.dim() == 1:
            ok = q.shape[0] == self.dof
        else:
            ok = q.dim() == 2 and q.shape[0] == x.shape[0] and q.shape[1] == self.dof
        if not ok:
            raise InputError(f"q must have shape ({self.dof},) or ({x.shape[0]}, {self.dof}), got {list(q.shape)}")
        if x.dtype != torch.float32 or q.dtype != torch.float32:
            raise InputError(f"x and q must be float32, got {x.dtype} and {q.dtype}")
        if x.device != self.centre.device or q.device != self.centre.device:
            raise InputError(f"x and q must be on the network's device {self.centre.device}, got {x.device} "
                             f"and {q.device}")
        return x.detach(), q.detach()

    def _work_rows(self, n: int) -> List[Tensor]:
        """Views of n rows of the work buffers; the buffers grow to the largest n seen and are kept."""
        if n != self._rows:
            if n > self._capacity:
                self._store = [torch.empty(n, w, device=self.centre.device) for w in self._widths]
                self._capacity = n
            self._work = [t[:n] for t in self._store]
            self._rows = n
        return self._work

    def _hidden_forward(self, x: Tensor, q: Tensor, work: List[Tensor]) -> Tensor:
        """Fill work[0..K-1] with h_1..h_K (N, width) and return f (N,) metres."""
        h = work[0]
        if self.dof > 0 and q.dim() == 1:
            bias = torch.addmv(self.first_b, self.first_q, q)  # (width,): q's part of layer 1, once per call
            torch.addmm(bias, x, self.first_x_t, out=h)
        else:
            torch.addmm(self.first_b, x, self.first_x_t, out=h)
            if self.dof > 0:
                h.addmm_(q, self.first_q_t)
        h.relu_()
        for k in range(1, self.layers):
            nxt = work[k]
            torch.addmm(self.hidden_b[k - 1], h, self.hidden_t[k - 1], out=nxt)
            nxt.relu_()
            h = nxt
        return torch.addmv(self.f_b, h, self.f_w)  # (N,)

    def _branch_forward(self, work: List[Tensor]) -> Tensor:
        """(N, 2) raw alpha and rho from h_B; keeps the branch's ReLU output in work[K + 2]."""
        u = torch.addmm(self.branch_in_b, work[self.branch_from - 1], self.branch_in_t, out=work[self.layers + 2])
        u.relu_()
        return torch.addmm(self.branch_out_b, u, self.branch_out_t)

    def _backward(self, work: List[Tensor], seed: Tensor, c_branch: Optional[Tensor]) -> Tensor:
        """(3, N) gradient of the network's part from seed = dd/dh_K (N, width) and the branch weights (N, 2).

        ``seed`` is work[K] and is overwritten. The mask goes from work[K] into work[K + 1] and the matmul
        back, since threshold_backward into another tensor ran twice as fast here as in place.
        """
        grad, masked = seed, work[self.layers + 1]
        for k in range(self.layers, 0, -1):  # grad holds dd/dh_k
            if k == self.branch_from and c_branch is not None:
                grad_u = torch.mm(c_branch, self.branch_out, out=work[self.layers + 3])  # (N, 32)
                masked_u = _relu_backward(grad_u, work[self.layers + 2], work[self.layers + 4])
                grad.addmm_(masked_u, self.branch_in)  # (N, width)
            _relu_backward(grad, work[k - 1], masked)  # dd/dz_k
            if k > 1:
                torch.mm(masked, self.hidden_w[k - 2], out=grad)  # dd/dh_{k-1}
        # (3, N): as W_1x^T masked^T, which took a third of the time of masked W_1x here (3 columns)
        return torch.mm(self.first_x_t, masked.t())


def _script(module: DirectQuery) -> torch.jit.ScriptModule:
    """``torch.jit.script(module)`` without its DeprecationWarning: TorchScript is in maintenance in torch 2.x,
    but it is what ``torch::jit::load`` reads and it runs the query faster than eager mode here."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*torch\.jit\.script.* is deprecated", category=DeprecationWarning)
        return torch.jit.script(module)


def _unwrapped(exc: Exception) -> Exception:
    """An InputError raised inside TorchScript (which reaches Python as torch.jit.Error) as itself again."""
    marker = "redsdf.errors.InputError: "
    text = str(exc)
    return InputError(text.rsplit(marker, 1)[1].strip()) if marker in text else exc


class FastQuery:
    """Distance and gradient of a ReDSDFNet without autograd, by the direct formulas of this module.

        query = FastQuery(net, threads=1)
        d, grad = query(x, q)  # x (N, 3) float32 metres, q (dof,) or (N, dof) -> d (N,) metres, grad (N, 3)

    The weights are copied once, here: rebuild the FastQuery when the network's weights change (after
    more training, say). Not thread-safe: one FastQuery per thread. For inference only: nothing
    here is differentiable.

    Args:
        net: the network (any width, depth, ``branch_from``, ``blend``, dof), on the device to query on.
        threads: if given, ``torch.set_num_threads(threads)`` once, here. That setting is process-wide: it
            changes every other torch computation in this process too.
        script: True runs the DirectQuery compiled by ``torch.jit.script``, which took about 6% less time
            per 132-point query here than running it eagerly (less dispatch per operation); False runs it
            eagerly, to step through or profile in Python. The numbers are the same.
    """

    def __init__(self, net: ReDSDFNet, threads: Optional[int] = None, script: bool = True):
        if threads is not None:
            if threads < 1:
                raise ValueError(f"threads must be at least 1, got {threads}")
            torch.set_num_threads(threads)
        module = DirectQuery(net)
        self.module = _script(module) if script else module
        if script:
            self._warm_up(net.dof, module.centre.device)

    def _warm_up(self, dof: int, device: torch.device) -> None:
        """Run each entry point twice on two points: TorchScript profiles the first two calls of a
        signature and optimises after them, which took tens of milliseconds here; a controller's first
        query should not."""
        x = torch.zeros(2, 3, device=device)
        for q in (torch.zeros(dof, device=device), torch.zeros(2, dof, device=device)):
            for _ in range(2):
                self.module(x, q)
                self.module.value(x, q)

    def __call__(self, x: Tensor, q: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """Distance (N,) metres and gradient (N, 3), new tensors, for x (N, 3) and q (dof,) or (N, dof).

        x and q are float32 tensors on the network's device; x in metres in the body's base frame, q in
        the body's joint order (None or shape (0,) for a static body). Raises InputError for a wrong
        shape, dtype or device.
        """
        try:
            return self.module(x, q)
        except torch.jit.Error as exc:
            raise _unwrapped(exc) from None

    def value(self, x: Tensor, q: Optional[Tensor] = None) -> Tensor:
        """(N,) distance in metres alone, by the forward pass only; same arguments as calling the query."""
        try:
            return self.module.value(x, q)
        except torch.jit.Error as exc:
            raise _unwrapped(exc) from None


def export_torchscript(net: ReDSDFNet, path: str | os.PathLike) -> Path:
    """Write ``net``'s DirectQuery, scripted, to ``path`` (under a temporary name first, then renamed).

    The file holds the folded weights and the code of ``forward(x, q) -> (distance, gradient)`` and
    ``value(x, q) -> distance``, with FastQuery's shapes and units. From C++::

        auto module = torch::jit::load(path);
        auto out = module.forward({x, q}).toTuple();  // x (N, 3) float32 metres, q (dof,) or (N, dof)
        auto distance = out->elements()[0].toTensor(), gradient = out->elements()[1].toTensor();
    """
    module = _script(DirectQuery(net))
    path = Path(path)
    with atomic_path(path) as tmp:
        module.save(str(tmp))
    return path


def load_torchscript(path: str | os.PathLike, map_location: str | torch.device | None = None):
    """The scripted DirectQuery written by ``export_torchscript``: call it as ``module(x, q)`` or ``.value``."""
    with warnings.catch_warnings():  # deprecated with TorchScript, and still what reads the file (see _script)
        warnings.filterwarnings("ignore", message=r".*torch\.jit\.load.* is deprecated", category=DeprecationWarning)
        return torch.jit.load(str(path), map_location=map_location)


class FastField(LearnedField):
    """A LearnedField of a ReDSDFNet whose queries run through a FastQuery: the same answers, in less time.

    The FastQuery is a snapshot of the weights at construction (see FastQuery); ``self.net`` stays the
    reference and is what ``checkpoint.save`` writes.
    """

    def __init__(self, net: ReDSDFNet, body_name: str, joint_names: tuple[str, ...] = (),
                 metadata: dict | None = None, threads: int | None = None):
        super().__init__(net, body_name, joint_names, metadata)
        self.query = FastQuery(self.net, threads=threads)

    @classmethod
    def from_field(cls, field: LearnedField, threads: int | None = None) -> "FastField":
        """A FastField over the same network, body and metadata as ``field``."""
        return cls(field.net, field.body_name, field.joint_names, field.metadata, threads=threads)

    def _query(self, x: Tensor, q: Tensor) -> tuple[Tensor, Tensor]:
        return self.query(x, q)

    def _query_distance(self, x: Tensor, q: Tensor) -> Tensor:
        return self.query.value(x, q)


class CudaGraphQuery:
    """The direct query for a fixed number of points on a CUDA device, captured once in a CUDA graph.

    A call copies x and q into the graph's input tensors, replays the captured kernels (one launch
    instead of about fifty) and returns copies of the outputs. It captures the eager DirectQuery:
    TorchScript's profiling runs could change what runs between the warm-up and the capture.

    Args:
        net: a ReDSDFNet on a CUDA device.
        points: N, the number of query points of every call.
        per_point_q: True if calls give q as (N, dof), False if as (dof,).
    """

    def __init__(self, net: ReDSDFNet, points: int, per_point_q: bool = False):
        device = net.centre.device
        if device.type != "cuda":
            raise ValueError(f"CudaGraphQuery needs a network on a CUDA device, got one on {device}")
        self.query = DirectQuery(net)
        self.x = torch.zeros(points, 3, device=device)
        self.q = torch.zeros((points, net.dof) if per_point_q else (net.dof,), device=device)
        side = torch.cuda.Stream(device)
        side.wait_stream(torch.cuda.current_stream(device))
        with torch.cuda.stream(side):
            for _ in range(3):  # allocate the work buffers and load the kernels before capturing
                self.query(self.x, self.q)
        torch.cuda.current_stream(device).wait_stream(side)
        self.graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(self.graph):
            self.distance, self.gradient = self.query(self.x, self.q)

    def __call__(self, x: Tensor, q: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """Distance (N,) and gradient (N, 3) for x of the captured shape (N, 3) and q (dof,) or (N, dof) as captured."""
        if x.shape != self.x.shape:
            raise InputError(f"this CUDA graph was captured for x of shape {tuple(self.x.shape)}, got {tuple(x.shape)}")
        if self.q.numel() > 0 and (q is None or q.shape != self.q.shape):
            raise InputError(f"this CUDA graph was captured for q of shape {tuple(self.q.shape)}, "
                             f"got {None if q is None else tuple(q.shape)}")
        self.x.copy_(x)
        if q is not None and self.q.numel() > 0:
            self.q.copy_(q)
        self.graph.replay()
        return self.distance.clone(), self.gradient.clone()
