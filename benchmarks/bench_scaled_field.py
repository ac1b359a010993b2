"""How far the default human's per-link field, scaled for a person of another size (``LinkField.scaled``), lies
from the exact distance of that person's meshes.

    python benchmarks/bench_scaled_field.py --json runs/bench_scaled_field.json

People: the default human scaled to 1.6 and 1.95 m, and at 1.75 m with other proportions (``bench_keypoint_fit``'s:
thighs 8 % and shins 6 % longer, upper arms 6 % and forearms 8 % shorter, a 5 % larger head). Points: 2000 per
pose near the surface (the surface's vertices moved by up to 3 cm along random directions, then the ones within
3 cm kept) and 2000 within 3 to 30 cm, at 4 seeded poses within 30 % of the joint ranges. Fields: the exact
groups composed (``LinkField.from_body``, scaled: what the scaling itself costs) and the shipped per-link model
(``--model``), scaled, each against the exact distance of the rescaled meshes. A segment's ratio scales its link
about its frame in all three directions (a longer and thicker thigh); a real person's longer thigh is longer, not
thicker, so the last row compares the per-segment body with one whose limbs are scaled along their length only
(exact distances of both): what per-segment ratios leave out.
"""

from __future__ import annotations

import argparse
import copy
import json

import numpy as np
import torch

from bench_keypoint_fit import PROPORTIONS

LIMBS = ("left_upperleg", "right_upperleg", "left_lowerleg", "right_lowerleg", "left_upperarm", "right_upperarm",
         "left_lowerarm", "right_lowerarm")


def points(body, q: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    """(near (N, 3), within 3 to 30 cm (M, 3)) metres around ``body`` at q, and their exact distances."""
    surface = np.concatenate([p.vertices for p in body.posed(q).parts])
    direction = rng.normal(size=(20000, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    x = surface[rng.choice(len(surface), 20000)] + direction * rng.uniform(-0.03, 0.3, (20000, 1))
    d = body.exact(x, q)[0]
    near, far = np.flatnonzero(np.abs(d) <= 0.03)[:2000], np.flatnonzero((d > 0.03) & (d <= 0.3))[:2000]
    return x[near], x[far]


def errors(field, body, poses: np.ndarray, seed: int = 0) -> dict:
    """Mean, p95 and max |field - exact| (mm) near the surface and within 3 to 30 cm, over ``poses``."""
    rng = np.random.default_rng(seed)
    found = {"near": [], "far": []}
    for q in poses:
        for band, x in zip(found, points(body, q, rng)):
            d = np.asarray(field.distance_only(x.astype(np.float32), q.astype(np.float32)))
            found[band].append(np.abs(d - body.exact(x, q)[0]))
    out = {}
    for band, values in found.items():
        values = np.concatenate(values) * 1e3
        out[band] = {"mean_mm": round(float(values.mean()), 3), "p95_mm": round(float(np.percentile(values, 95)), 3),
                     "max_mm": round(float(values.max()), 3), "points": int(len(values))}
    return out


def length_only(body):
    """``body`` (per-segment ratios) with its limbs' meshes scaled by their ratios along their length (each link
    frame's y) only, their thickness that of the whole body's scale."""
    from redsdf.geometry.bodies import Body

    other = copy.copy(body)
    other.__dict__.pop("exact", None)
    scale = body.spec.scale
    links = []
    for name, link in zip(body.link_names, body.links):
        if name in LIMBS:
            back = scale / body.link_ratio[name]
            link = Body(link.name, tuple(p.copy().apply_scale([back, 1.0, back]) for p in link.parts))
        links.append(link)
    other.links = tuple(links)
    return other


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="human-links", help="the shipped per-link model of the default human")
    parser.add_argument("--poses", type=int, default=4)
    parser.add_argument("--json", help="write the results here too")
    args = parser.parse_args()
    torch.set_num_threads(1)
    import redsdf
    from redsdf.geometry.articulated import load_articulated, load_human
    from redsdf.model.links import LinkField

    human = load_articulated("human")
    rng = np.random.default_rng(3)
    poses = rng.uniform(0.3 * human.limits[:, 0], 0.3 * human.limits[:, 1], (args.poses, human.dof))
    composed, model = LinkField.from_body(human), redsdf.load(args.model)
    people = {"1.60 m": load_human(1.6), "1.95 m": load_human(1.95), "1.75 m, proportions": load_human(1.75, PROPORTIONS)}
    results = {}
    print("| person | field | within 3 cm: mean / p95 / max (mm) | 3 to 30 cm: mean / p95 / max (mm) |\n|---|---|---|---|")
    rows = [("1.787 m (the default human)", f"{args.model}", model, human)]
    for label, person in people.items():
        rows += [(label, "exact groups, scaled", composed.scaled(*person.size), person),
                 (label, f"{args.model}, scaled", model.scaled(*person.size), person)]
    proportioned = people["1.75 m, proportions"]
    rows.append(("1.75 m, proportions: limbs longer, not thicker", "exact distance of the per-segment body",
                 type("Exact", (), {"distance_only": staticmethod(lambda x, q: proportioned.exact(x, q)[0])}),
                 length_only(proportioned)))
    for label, name, field, body in rows:
        found = results.setdefault(label, {})[name] = errors(field, body, poses)
        print(f"| {label} | {name} | " + " | ".join(f"{b['mean_mm']} / {b['p95_mm']} / {b['max_mm']}"
                                                  for b in found.values()) + " |", flush=True)
    if args.json:
        from redsdf.atomic import write_text

        write_text(args.json, json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
