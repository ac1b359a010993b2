"""The direct distance-and-gradient query against its reference, the autograd path of ReDSDFNet."""

import numpy as np
import pytest
import torch

from redsdf.errors import InputError
from redsdf.model import LearnedField, ReDSDFConfig, ReDSDFNet
from redsdf.model.fast import (CudaGraphQuery, DirectQuery, FastField, FastQuery, export_torchscript,
                               load_torchscript)

SMALL = dict(hidden=32, layers=3, branch=8)
CASES = {  # name: (config, dof)
    "paper": (ReDSDFConfig(hidden=512), 0),  # 512 x 5, branch from layer 2
    "default": (ReDSDFConfig(), 1),  # 256 x 5
    "small-static": (ReDSDFConfig(**SMALL), 0),
    "small-dof3": (ReDSDFConfig(**SMALL), 3),
    "branch-from-1": (ReDSDFConfig(**SMALL, branch_from=1), 2),
    "branch-from-last": (ReDSDFConfig(**SMALL, branch_from=3), 2),
    "no-blend": (ReDSDFConfig(**SMALL, blend=False), 2),
    "raw-inputs": (ReDSDFConfig(**SMALL, normalise_inputs=False), 2),
    "blend-in-metres": (ReDSDFConfig(**SMALL, blend_units="metres", rho_low=0.5, rho_high=1.5), 2),
    "no-radial-prior": (ReDSDFConfig(**SMALL, radial_prior=False), 2),
    "no-blend-no-prior": (ReDSDFConfig(**SMALL, blend=False, radial_prior=False), 1),
    "two-layers": (ReDSDFConfig(hidden=16, layers=2, branch=4, branch_from=2), 4),
}
CENTRE = np.array([0.1, -0.2, 0.3])


def _net(config: ReDSDFConfig, dof: int, seed: int = 0) -> ReDSDFNet:
    """A network with random weights large enough that alpha, rho and the blend vary over the points."""
    torch.manual_seed(seed)
    net = ReDSDFNet(config, dof=dof)
    with torch.no_grad():
        for name, p in net.named_parameters():  # about unit activations, biases that move the ReLU kinks
            p.normal_(0.0, 0.3 if name.endswith("bias") else 1.5 / p.shape[-1] ** 0.5)
        net.branch[2].bias[0] += 3.0  # alpha about 4 per unit: s runs from about 0 at x_c to 1 far away
    net.set_frame(CENTRE, 0.5, -np.linspace(1, 2, dof), np.linspace(0.5, 3, dof))
    return net.eval()


def _points(n: int, seed: int = 0) -> torch.Tensor:
    """(n, 3) float32 metres: x_c itself, points within 1 mm of it, 0..6 m (through the blend, whose rho is 0.5 to
    1.5 m in metres and 2.5 to 5 m in units of the length 0.5 m), and 100 m away."""
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    radius = np.concatenate([[0.0], rng.uniform(0, 1e-3, n // 8), rng.uniform(0, 6, n - 1 - 2 * (n // 8)),
                             np.full(n // 8, 100.0)])
    return torch.tensor(CENTRE + direction * radius[:, None], dtype=torch.float32)


def _configurations(net: ReDSDFNet, n: int, seed: int = 1) -> torch.Tensor:
    """(n, dof) float32 configurations within and a little beyond the joint limits."""
    rng = np.random.default_rng(seed)
    low, high = net.q_low.numpy(), net.q_high.numpy()
    return torch.tensor(rng.uniform(low - 0.2, high + 0.2, (n, net.dof)), dtype=torch.float32)


def _assert_agree(distance, gradient, reference, what: str) -> None:
    """Float32 agreement with the autograd reference; the message names the largest difference and where."""
    torch.testing.assert_close(distance, reference.distance, rtol=1e-4, atol=1e-5, msg=lambda m: f"{what} d: {m}")
    torch.testing.assert_close(gradient, reference.gradient, rtol=1e-4, atol=1e-4, msg=lambda m: f"{what} grad: {m}")


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    config, dof = CASES[request.param]
    net = _net(config, dof)
    return request.param, net, FastQuery(net), FastQuery(net, script=False)


def test_agrees_with_autograd_for_one_configuration(case):
    name, net, scripted, eager = case
    x = _points(96)
    q = _configurations(net, 1)[0]
    reference = net(x, q.expand(len(x), -1), create_graph=False)
    for label, query in (("scripted", scripted), ("eager", eager)):
        _assert_agree(*query(x, q), reference, f"{name}, {label}, q (dof,)")
        torch.testing.assert_close(query.value(x, q), reference.distance, rtol=1e-4, atol=1e-5)


def test_agrees_with_autograd_for_one_configuration_per_point(case):
    name, net, scripted, eager = case
    x = _points(80, seed=2)
    q = _configurations(net, len(x))
    reference = net(x, q, create_graph=False)
    for label, query in (("scripted", scripted), ("eager", eager)):
        _assert_agree(*query(x, q), reference, f"{name}, {label}, q (N, dof)")
        torch.testing.assert_close(query.value(x, q), reference.distance, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("name", ["small-dof3", "blend-in-metres"])
def test_the_blend_is_exercised(name):
    """The random networks above must reach both ends of the blend, or the agreement tests say little."""
    net = _net(*CASES[name])
    x = _points(96)
    q = _configurations(net, len(x))
    _, alpha, rho, _ = (t.detach() for t in net.blend(x, q))
    s = net.blend_weight(x, q)
    radius = torch.linalg.vector_norm(x - net.centre, dim=1)
    torch.testing.assert_close(s, torch.sigmoid(alpha * (radius / float(net.blend_scale) - rho)))
    assert s.min() < 0.1 and s.max() > 0.9 and ((s > 0.2) & (s < 0.8)).sum() >= 5, (s.min(), s.max())
    assert alpha.std() > 0.01 and rho.std() > 0.01, "alpha and rho must vary with x"


def test_work_buffers_grow_and_shrink():
    net = _net(*CASES["small-dof3"])
    query = FastQuery(net)
    q = _configurations(net, 1)[0]
    first = None
    for n in (5, 300, 0, 7, 300, 1):
        x = _points(n, seed=n) if n > 1 else _points(8)[3:3 + n]
        d, g = query(x, q)
        _assert_agree(d, g, net(x, q.expand(n, -1), create_graph=False), f"N={n}")
        first = (d.clone(), d) if first is None else first
    assert torch.equal(*first), "a returned distance was overwritten by a later call"


def test_weights_are_a_snapshot():
    net = _net(*CASES["small-static"])
    query = FastQuery(net)
    x = _points(16)
    before = query(x)[0].clone()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(1.0)
    assert torch.equal(query(x)[0], before), "the query must hold copies of the weights, not views"
    assert not torch.allclose(FastQuery(net)(x)[0], before), "a rebuilt query must see the new weights"


def test_torchscript_round_trip(tmp_path):
    net = _net(*CASES["small-dof3"])
    path = export_torchscript(net, tmp_path / "query.pt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["query.pt"], "no temporary file may be left"
    loaded = load_torchscript(path)
    x, q = _points(40), _configurations(net, 40)
    expected = FastQuery(net)(x, q)
    for _ in range(3):  # TorchScript optimises after its first calls; the numbers must not change
        d, g = loaded(x, q)
        assert torch.equal(d, expected[0]) and torch.equal(g, expected[1])
    assert torch.equal(loaded.value(x, q[0]), FastQuery(net).value(x, q[0]))


def test_bad_input_is_one_line_input_error():
    net = _net(*CASES["small-dof3"])
    for query in (FastQuery(net), FastQuery(net, script=False)):
        with pytest.raises(InputError, match=r"x must have shape \(N, 3\), got \[4, 2\]"):
            query(torch.zeros(4, 2), torch.zeros(3))
        with pytest.raises(InputError, match=r"q must have shape \(3,\) or \(4, 3\), got \[4, 2\]"):
            query(torch.zeros(4, 3), torch.zeros(4, 2))
        with pytest.raises(InputError, match="q is required"):
            query(torch.zeros(4, 3))
        with pytest.raises(InputError, match="float32"):
            query(torch.zeros(4, 3, dtype=torch.float64), torch.zeros(3))
    with pytest.raises(TypeError, match="ReDSDFNet"):
        FastQuery(torch.nn.Linear(3, 1))


def test_fast_field_speaks_the_field_contract():
    net = _net(*CASES["small-dof3"])
    joints = ("a", "b", "c")
    reference = LearnedField(net, "thing", joints)
    fast = FastField.from_field(reference)
    x = _points(30).numpy().astype(np.float64)
    for q in (np.array([0.1, 0.2, -0.3]), _configurations(net, 30).numpy()):
        d, g = fast.distance(x, q)
        d_ref, g_ref = reference.distance(x, q)
        assert isinstance(d, np.ndarray) and d.shape == (30,) and g.shape == (30, 3)
        np.testing.assert_allclose(d, d_ref, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(g, g_ref, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(fast.distance_only(x, q), d_ref, rtol=1e-4, atol=1e-5)
    with pytest.raises(InputError, match="q must have shape"):
        fast.distance(x, np.zeros(2))


def test_threads_argument_sets_torch_threads():
    before = torch.get_num_threads()
    try:
        FastQuery(_net(*CASES["small-static"]), threads=1, script=False)
        assert torch.get_num_threads() == 1
        with pytest.raises(ValueError, match="at least 1"):
            FastQuery(_net(*CASES["small-static"]), threads=0)
    finally:
        torch.set_num_threads(before)


CUDA_REASON = "no CUDA device on this machine; the CUDA and CUDA graphs paths are checked where one is present"


@pytest.mark.skipif(not torch.cuda.is_available(), reason=CUDA_REASON)
@pytest.mark.parametrize("name", ["paper", "small-dof3", "no-blend"])
def test_cuda_and_cuda_graph_agree_with_autograd(name):
    net = _net(*CASES[name])
    q = _configurations(net, 1)[0].cuda()
    x, x_new = _points(132).cuda(), _points(132, seed=5).cuda()
    net = net.cuda()
    reference = net(x, q.expand(len(x), -1), create_graph=False)
    _assert_agree(*FastQuery(net)(x, q), reference, f"{name}, CUDA")
    _assert_agree(*DirectQuery(net)(x, q), reference, f"{name}, CUDA eager")
    graph = CudaGraphQuery(net, points=len(x))
    for _ in range(2):  # replays reuse the captured buffers
        _assert_agree(*graph(x, q), reference, f"{name}, CUDA graph")
    reference_new = net(x_new, q.expand(len(x_new), -1), create_graph=False)
    _assert_agree(*graph(x_new, q), reference_new, f"{name}, CUDA graph, new x")  # it must read the new input


def test_bench_command_times_every_method(tmp_path, capsys):
    """The benchmark at one thread: its table prints the numbers of its JSON, and the fused query is not slower
    than the autograd path it replaces (medians of calls timed in turn within the run; 1.5 times is generous: at
    this size it is about a third of it)."""
    import json

    from test_cli import run

    code, printed, _ = run(capsys, "bench", "--repeats", "5", "--threads", "1", "--hidden", "16", "--layers", "3",
                           "--mesh", "table", "--json", tmp_path / "bench.json")
    assert code == 0
    result = json.loads((tmp_path / "bench.json").read_text())
    latency = result["latency"]["1"]
    assert set(latency) == {"fast", "fast (eager)", "distance() (public, validated)", "autograd", "roofline",
                            "exact mesh"}
    roofline = latency["roofline"]["median_ms"]
    for method, row in latency.items():
        cells = [row["median_ms"], row["p99_ms"], row["cpu_median_ms"], row["median_ms"] / roofline]
        line = f"| {method} | " + " | ".join(f"{c:.{3 if k < 3 else 2}f}" for k, c in enumerate(cells)) + " |"
        assert line in printed, f"{method}: the table does not print its JSON numbers ({line})"
    assert latency["fast"]["median_ms"] <= 1.5 * latency["autograd"]["median_ms"], latency
    assert latency["fast"]["cpu_median_ms"] <= 1.5 * latency["autograd"]["cpu_median_ms"], latency
    throughput = result["throughput"]["1"]
    assert throughput["fast, value + gradient"] >= throughput["autograd, value + gradient"] / 1.5, throughput
