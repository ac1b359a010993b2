"""Timing of distance queries against their baselines, measured in one run.

``benchmark()`` times, at each thread count, for one network (random weights, or a checkpoint):

- latency of one value + gradient query of ``points`` points (132: the paper's points of interest) by
  FastQuery, by the autograd path ``net(x, q, create_graph=False)``, by a bare-matmul roofline (the
  2 (layers - 1) products of N x width by width x width that any value + gradient query must do, with
  preallocated outputs) and, with ``mesh``, by the exact signed distance to that demo mesh;
- throughput over ``throughput_points`` points, value only and value + gradient, for FastQuery and
  autograd, in chunks of ``chunk`` points (one call with 100k rows would need gigabytes of activations);
- how the latency of each grows with N over ``sizes``.

The methods are timed in turn within each repeat, so that a load that changes during the run falls
on all of them alike. Each time is a wall-clock time; the CPU time of the process (all its threads)
is recorded beside it, which reads better on a machine shared with other jobs.
``format_benchmark(result)`` prints the result as markdown tables.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from typing import Callable

import numpy as np
import torch

from redsdf.model.checkpoint import load
from redsdf.model.field import Field
from redsdf.model.fast import FastField, FastQuery
from redsdf.model.redsdf import ReDSDFConfig, ReDSDFNet

SIZES = (32, 64, 132, 256, 512, 1024, 2048, 4096)
LATENCY_METHODS = ("fast", "fast (eager)", "distance() (public, validated)", "autograd", "roofline", "exact mesh")


def benchmark(threads: tuple[int, ...] = (1, 2), repeats: int = 200, points: int = 132, hidden: int = 512,
              layers: int = 5, dof: int = 0, model: str | os.PathLike | None = None, mesh: str | None = None,
              sizes: tuple[int, ...] = SIZES, throughput_points: int = 100_000, throughput_repeats: int = 3,
              chunk: int = 4096, seed: int = 0) -> dict:
    """Time the queries; returns a JSON-able dict that ``format_benchmark`` prints.

    Args:
        threads: torch thread counts to measure at, each set with ``torch.set_num_threads`` in turn.
        repeats: timed calls per method at ``points`` points; at a size N of ``sizes`` it is scaled by
            points / N (at least 3), so that every size costs about the same time.
        points: N of the latency measurement.
        hidden, layers, dof: the random network's architecture (ignored with ``model``).
        model: a checkpoint folder to time instead of a random network (``redsdf.load``).
        mesh: a demo body (``table``, ``human``) whose exact distance is timed on the same points.
        sizes: the N of the growth measurement.
        throughput_points, throughput_repeats, chunk: the throughput measurement.
        seed: of the random weights and points.
    """
    if min(threads) < 1 or repeats < 1 or points < 1:
        raise ValueError(f"threads, repeats and points must be positive, got {threads}, {repeats}, {points}")
    net, description = _network(model, hidden, layers, dof, seed)
    exact, body = _exact(mesh)
    centre = body.centre if body is not None else net.centre.numpy().astype(float)
    extent = 1.5 * body.radius if body is not None else 1.0
    rng = np.random.default_rng(seed)
    q = (net.q_low + net.q_high) / 2  # (dof,): the middle of the joint range
    original_threads = torch.get_num_threads()
    result = {
        "network": description, "points": points, "repeats": repeats, "mesh": mesh, "threads": list(threads),
        "torch": torch.__version__, "cpus": len(os.sched_getaffinity(0)),
        "processor": platform.processor() or platform.machine(), "load_before": os.getloadavg()[0],
        "latency": {}, "throughput": {}, "growth": {},
    }
    try:
        for count in threads:
            torch.set_num_threads(count)
            query, eager = FastQuery(net), FastQuery(net, script=False)
            public = FastField(net, "bench", tuple(f"q{k}" for k in range(net.dof)))  # what redsdf.load gives

            def methods(n: int) -> dict[str, Callable[[], object]]:
                return _methods(net, query, eager, exact, _points(rng, centre, extent, n), q, public)

            result["latency"][str(count)] = _time_all(methods(points), repeats)
            growth = {}
            for n in sizes:
                timed = _time_all(methods(n), max(3, repeats * points // n))
                growth[str(n)] = {k: v["median_ms"] for k, v in timed.items() if k != "fast (eager)"}
            result["growth"][str(count)] = growth
            x_many = _points(rng, centre, extent, throughput_points)
            result["throughput"][str(count)] = _throughput(net, query, q, x_many, chunk, throughput_repeats)
    finally:
        torch.set_num_threads(original_threads)
    result["load_after"] = os.getloadavg()[0]
    return result


def _network(model, hidden: int, layers: int, dof: int, seed: int) -> tuple[ReDSDFNet, str]:
    """The network to time, eval mode, and a one-line description of it."""
    if model is not None:
        field = load(model)
        config = field.net.config
        return field.net.eval(), (f"checkpoint {model} ({field.body_name}): hidden {config.hidden}, layers "
                                  f"{config.layers}, branch from {config.branch_from}, dof {field.net.dof}")
    torch.manual_seed(seed)
    config = ReDSDFConfig(hidden=hidden, layers=layers)
    return ReDSDFNet(config, dof=dof).eval(), (f"random weights: hidden {hidden}, layers {layers}, branch from "
                                               f"{config.branch_from}, dof {dof}")


def _exact(mesh: str | None):
    """ExactDistance of the demo body ``mesh`` and the body, or (None, None) without a mesh."""
    if mesh is None:
        return None, None
    from redsdf.geometry.bodies import demo_body
    from redsdf.geometry.exact import ExactDistance

    body = demo_body(mesh)
    return ExactDistance(body), body


def _points(rng: np.random.Generator, centre: np.ndarray, extent: float, n: int) -> torch.Tensor:
    """(n, 3) float32 metres, uniform in a cube of half-size ``extent`` around ``centre``."""
    return torch.tensor(centre + rng.uniform(-extent, extent, (n, 3)), dtype=torch.float32)


def _methods(net: ReDSDFNet, query: FastQuery, eager: FastQuery, exact, x: torch.Tensor,
             q: torch.Tensor, public: FastField) -> dict[str, Callable[[], object]]:
    """Zero-argument callables, one per method, each answering value + gradient at the points x (N, 3)."""
    q_rows = q.expand(len(x), -1)  # (N, dof), made outside the timing as a caller would hold it
    width, products = net.config.hidden, 2 * (net.config.layers - 1)
    generator = torch.Generator().manual_seed(0)
    a = [torch.randn(len(x), width, generator=generator) for _ in range(products)]
    b = [torch.randn(width, width, generator=generator) for _ in range(products)]
    c = [torch.empty(len(x), width) for _ in range(products)]

    def roofline() -> None:
        for a_k, b_k, c_k in zip(a, b, c):
            torch.mm(a_k, b_k, out=c_k)

    methods = {"fast": lambda: query(x, q), "fast (eager)": lambda: eager(x, q),
               "distance() (public, validated)": lambda: public.distance(x, q),
               "autograd": lambda: net(x, q_rows, create_graph=False), "roofline": roofline}
    if exact is not None:
        x_np = x.numpy().astype(np.float64)
        methods["exact mesh"] = lambda: exact(x_np)
    return methods


def _time_all(methods: dict[str, Callable[[], object]], repeats: int, warm_up: int = 3) -> dict[str, dict]:
    """Median and 99th percentile wall-clock ms, and median process CPU ms, of each method, timed in turn."""
    for fn in methods.values():
        for _ in range(warm_up):
            fn()
    wall = {k: [] for k in methods}
    cpu = {k: [] for k in methods}
    for _ in range(repeats):
        for name, fn in methods.items():
            start_cpu, start = time.process_time(), time.perf_counter()
            fn()
            wall[name].append(time.perf_counter() - start)
            cpu[name].append(time.process_time() - start_cpu)
    return {k: {"median_ms": 1e3 * statistics.median(wall[k]), "p99_ms": 1e3 * float(np.percentile(wall[k], 99)),
                "cpu_median_ms": 1e3 * statistics.median(cpu[k])} for k in methods}


def _throughput(net: ReDSDFNet, query: FastQuery, q: torch.Tensor, x: torch.Tensor, chunk: int,
                repeats: int) -> dict[str, float]:
    """Points per second over all of x (M, 3), in chunks of ``chunk`` rows; the best of ``repeats`` passes."""
    q_rows = q.expand(chunk, -1)
    chunks = list(torch.split(x, chunk))
    methods = {
        "fast, value": lambda c: query.value(c, q),
        "fast, value + gradient": lambda c: query(c, q),
        "autograd, value": lambda c: net.value(c, q_rows[: len(c)]),
        "autograd, value + gradient": lambda c: net(c, q_rows[: len(c)], create_graph=False),
    }
    rates = {}
    for name, fn in methods.items():
        fn(chunks[0])  # warm-up
        best = float("inf")
        for _ in range(max(1, repeats)):
            start = time.perf_counter()
            for c in chunks:
                fn(c)
            best = min(best, time.perf_counter() - start)
        rates[name] = len(x) / best
    return rates


def format_benchmark(result: dict) -> str:
    """The result of ``benchmark`` as markdown: latency, throughput, and growth with N."""
    threads = [str(t) for t in result["threads"]]
    lines = [f"Network: {result['network']}; torch {result['torch']}, {result['cpus']} CPU(s) "
             f"({result['processor']}), load average {result['load_before']:.1f} before and "
             f"{result['load_after']:.1f} after the run.", "",
             f"Latency of value + gradient at {result['points']} points, {result['repeats']} calls each "
             "(ms; CPU is the process's CPU time, all threads; x roofline is the median's ratio):", "",
             "| method | " + " | ".join(f"{t} thr: median | p99 | CPU | x roofline" for t in threads) + " |",
             "|---|" + "---:|---:|---:|---:|" * len(threads)]
    for method in LATENCY_METHODS:
        if method not in result["latency"][threads[0]]:
            continue
        cells = []
        for t in threads:
            row, roof = result["latency"][t][method], result["latency"][t]["roofline"]["median_ms"]
            cells.append(f"{row['median_ms']:.3f} | {row['p99_ms']:.3f} | {row['cpu_median_ms']:.3f} | "
                         f"{row['median_ms'] / roof:.2f}")
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    lines += ["", "Throughput (points per second, best pass):", "",
              "| method | " + " | ".join(f"{t} thread(s)" for t in threads) + " |",
              "|---|" + "---:|" * len(threads)]
    for method in result["throughput"][threads[0]]:
        lines.append(f"| {method} | " + " | ".join(f"{result['throughput'][t][method]:,.0f}" for t in threads) + " |")
    methods = list(next(iter(result["growth"][threads[0]].values())))
    lines += ["", "Growth with N (median ms of value + gradient):", "",
              "| N | " + " | ".join(f"{m}, {t} thr" for t in threads for m in methods) + " |",
              "|---:|" + "---:|" * (len(threads) * len(methods))]
    for n in result["growth"][threads[0]]:
        lines.append(f"| {n} | " + " | ".join(f"{result['growth'][t][n][m]:.3f}" for t in threads
                                              for m in methods) + " |")
    return "\n".join(lines)


def compare_models(models, points: int = 132, repeats: int = 200, threads: int = 1,
                   offsets: tuple[float, float] = (0.02, 0.20), seed: int = 0) -> dict:
    """Time checkpoints of one body against its exact distance, on the same points and configuration.

    ``models`` is a list of checkpoint folders (or shipped names), or a dict of names to folders or Field objects
    (a voxel cache, say); the first one's body is the one timed.

    Every model answers through the public ``distance(x, q)`` (validated, value + gradient), as a controller
    calls it; the exact distance is ``ExactField`` of the body the first model was trained on (for an
    articulated body the link-frame branch and bound of ``ArticulatedDistance``). The points lie ``offsets``
    (metres) from the posed body's surface in random directions, like points of interest on an arm beside it;
    q is the body's reference configuration. Returns a JSON-able dict that ``format_comparison`` prints.
    """
    from redsdf.evaluation.evaluate import body_for
    from redsdf.model.field import ExactField
    from redsdf.data.surface import sample_dense

    if not models:
        raise ValueError("give at least one model to time")
    named = models if isinstance(models, dict) else {str(m): m for m in models}
    fields = {name: m if isinstance(m, Field) else load(m) for name, m in named.items()}
    body = body_for(next(iter(fields.values())))
    q = body.default_q if body.dof else None
    posed = body.posed(q) if body.dof else body
    rng = np.random.default_rng(seed)
    surface = sample_dense(posed, 2 * points, seed=seed)[0][:points]  # some samples fall inside other parts
    direction = rng.normal(size=surface.shape)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    x = torch.tensor(surface + direction * rng.uniform(*offsets, (len(surface), 1)), dtype=torch.float32)
    q_t = None if q is None else torch.tensor(q, dtype=torch.float32)
    methods = {name: (lambda f=field: f.distance(x, q_t)) for name, field in fields.items()}
    methods["exact distance"] = lambda f=ExactField(body): f.distance(x, q_t)
    original = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        timings = _time_all(methods, repeats)
    finally:
        torch.set_num_threads(original)
    kinds = {name: type(field).__name__ for name, field in fields.items()}
    return {"body": body.name, "points": len(x), "repeats": repeats, "threads": threads, "offsets_m": list(offsets),
            "torch": torch.__version__, "load_average": os.getloadavg()[0], "timings": timings, "kinds": kinds}


def format_comparison(result: dict) -> str:
    """The result of ``compare_models`` as a markdown table, each method's median against the exact distance's."""
    exact = result["timings"]["exact distance"]["median_ms"]
    lines = [f"{result['body']}: value + gradient at {result['points']} points {result['offsets_m'][0]:g} to "
             f"{result['offsets_m'][1]:g} m from the surface, {result['repeats']} calls each, {result['threads']} "
             f"thread(s), torch {result['torch']}, load average {result['load_average']:.1f}", "",
             "| method | kind | median ms | p99 ms | CPU ms | x exact |", "|---|---|---:|---:|---:|---:|"]
    for name, row in result["timings"].items():
        kind = result["kinds"].get(name, "ExactField")
        lines.append(f"| {name} | {kind} | {row['median_ms']:.3f} | {row['p99_ms']:.3f} | {row['cpu_median_ms']:.3f} "
                     f"| {row['median_ms'] / exact:.2f} |")
    return "\n".join(lines) + "\n"
