"""Three measurements behind statements in docs/training.md and the README, each a subcommand.

    python benchmarks/field_facts.py centre-distance            # how far ||x - x_c|| is from the distance
    python benchmarks/field_facts.py ecomann-sheets BODY MODEL  # extra 0-level sheets of a trained ECoMaNN
    python benchmarks/field_facts.py sphere-prior '{}' '{}' '{}' # a 64-wide ReDSDF on a 0.3 m sphere, 600 steps

``centre-distance``: the mean relative error of ||x - x_c|| against the exact distance to the table and the
human on 20k random points per shell of 1-3, 3-5, 5-20 and 20-100 bounding radii, and ECoMaNN's augmentation
reach (9 steps of its PCA point spacing on 100k surface points). ``ecomann-sheets``: the learned 0-level set by
marching cubes (96^3), the share of it farther than 7 cm from the mesh, and the distance from the mesh's own
surface points to it. ``sphere-prior``: SurfaceDataConfig, ReDSDFConfig and LossConfig overrides as Python
dicts; prints the near-surface report.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np


def centre_distance() -> None:
    from redsdf.data.augment import ECOMANN_LEVELS, pca_step
    from redsdf.geometry.bodies import load_body
    from redsdf.geometry.exact import ExactDistance
    from redsdf.data.surface import sample_dense

    for name in ("table", "human"):
        body = load_body(name)
        exact = ExactDistance(body)
        rng = np.random.default_rng(0)
        for low, high in ((1, 3), (3, 5), (5, 20), (20, 100)):
            direction = rng.normal(size=(20_000, 3))
            direction /= np.linalg.norm(direction, axis=1, keepdims=True)
            radius = body.radius * rng.uniform(low, high, size=(20_000, 1))
            true, _ = exact(body.centre + direction * radius)
            print(f"{name}: {low}-{high} r: ||x - x_c|| off by {np.mean(np.abs(radius[:, 0] - true) / true) * 100:.1f} %")
        points, _ = sample_dense(body, 100_000, seed=0)
        step = pca_step(points)
        print(f"{name}: ECoMaNN step {step * 1e3:.2f} mm, reach {ECOMANN_LEVELS * step * 1e3:.1f} mm")


def ecomann_sheets(body_name: str, model_path: str) -> None:
    import trimesh

    import redsdf
    from redsdf.geometry.bodies import Body, load_body
    from redsdf.geometry.exact import ExactDistance
    from redsdf.evaluation.level_sets import level_set_mesh
    from redsdf.data.surface import sample_dense

    body, model = load_body(body_name), redsdf.load(model_path)
    mesh = level_set_mesh(model, body.centre, body.radius, level=0.0, resolution=96)
    learned, _ = trimesh.sample.sample_surface(mesh, 30_000, seed=1)
    to_body = np.abs(ExactDistance(body)(learned)[0])
    true, _ = sample_dense(body, 30_000, seed=1)
    to_learned = np.abs(ExactDistance(Body("learned", (mesh,)))(true)[0])
    print(f"learned 0-level -> mesh: mean {to_body.mean() * 1e3:.1f} mm, share farther than 7 cm "
          f"{(to_body > 0.07).mean() * 100:.1f} %")
    print(f"mesh -> learned 0-level: mean {to_learned.mean() * 1e3:.1f} mm, median {np.median(to_learned) * 1e3:.1f} mm")


def sphere_prior(data: str, model: str, loss: str) -> None:
    import ast

    import torch
    import trimesh

    from redsdf.data.dataset import SurfaceDataConfig, build_static
    from redsdf.evaluation.evaluate import EvalConfig, evaluate
    from redsdf.geometry.bodies import Body
    from redsdf.training.loss import LossConfig
    from redsdf.model import ReDSDFConfig
    from redsdf.training.train import TrainConfig, train

    torch.set_num_threads(1)
    body = Body("sphere", (trimesh.creation.icosphere(subdivisions=4, radius=0.3),))
    work = Path(tempfile.mkdtemp())
    dataset = build_static(body, work / "data", SurfaceDataConfig(surface_points=4000, **ast.literal_eval(data)))
    network = ReDSDFConfig(hidden=64, layers=3, branch=16, branch_from=2, **ast.literal_eval(model))
    config = TrainConfig(epochs=30, steps_per_epoch=20, lr=3e-3, batch_size=512, val_rows=2000, model=network,
                         progress=False, loss=LossConfig(**ast.literal_eval(loss)))
    trained = train(dataset, work / "model", config)
    report = evaluate(trained, body, config=EvalConfig(near_points=3000, mid_points=1000, far_points=1000,
                                                       chamfer_resolution=0))
    print(f"near MAE {report['near']['mae_mm']:.2f} mm, sign {report['near']['sign_accuracy'] * 100:.1f} %")


if __name__ == "__main__":
    commands = {"centre-distance": centre_distance, "ecomann-sheets": ecomann_sheets, "sphere-prior": sphere_prior}
    if len(sys.argv) < 2 or sys.argv[1] not in commands:
        raise SystemExit(f"usage: {__doc__.splitlines()[2].strip()} (or ecomann-sheets, sphere-prior)")
    commands[sys.argv[1]](*sys.argv[2:])
