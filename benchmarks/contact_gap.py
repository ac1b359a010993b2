"""How far apart the meshes were when the simulation reported a self-contact: the episodes of a whole-body run
that ended in one, replayed to that step.

    python benchmarks/contact_gap.py runs/wbc26 [--episodes 30] [--methods perlink-task ...] [--samples 20000]

The simulation collides each link's convex pieces, which stand up to a few millimetres out of its meshes
(``benchmarks/collision_pieces.py``), so a contact at a hundredth of a millimetre between pieces may be a gap
between the meshes every distance model here is built from. For each episode of the run (its first N seeds with
``--episodes``; the methods given, else every method but none) that ended in a self-contact, the episode is played
again from the run's set-up by the current code (refused if the run's method definitions differ from the current
ones, and flagged if the replay does not end in the same contact), the robot taken at the step of the contact, and
the two links' meshes compared: ``samples`` seeded surface points and the vertices of each, the signed exact
distance of each to the other, the smallest (negative: the meshes overlap). Prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import trimesh

from redsdf.experiments.methods import resolved_methods
from redsdf.experiments.runner import EPISODES_FILE, read_records


def mesh_gap(body, q: np.ndarray, a: str, b: str, samples: int) -> float:
    """Metres between the meshes of links a and b of ``body`` at q (body dof,), from seeded surface samples of
    both; negative where they overlap."""
    names = list(body.link_names)
    poses = body.link_poses(q)[0]
    gaps = []
    for this, other in ((a, b), (b, a)):
        k = names.index(this)
        mesh = body.links[k].as_mesh()
        points, _ = trimesh.sample.sample_surface(mesh, samples, seed=0)
        local = np.concatenate([points, mesh.vertices])
        x = local @ poses[k, :3, :3].T + poses[k, :3, 3]
        distance, _, _ = body.exact.query(x, poses, np.array([names.index(other)]))
        gaps.append(float(distance.min()))
    return min(gaps)


def replayed_q(setup: str, method: str, seed: int, steps: int) -> tuple[np.ndarray, dict]:
    """The controlled joints (the task's order) after step ``steps`` of an episode played again, and its record."""
    from redsdf.experiments.wbc import run_episode

    seen: list[np.ndarray] = []
    record = run_episode(setup, method, seed, observer=lambda step, env, q: seen.append(np.array(q)))
    return seen[steps - 1], record


def _same_definition(now: dict, then: dict | None) -> bool:
    """A method defined now as when the run was made; an option added since counts as the same while it is off."""
    return then is not None and set(then) <= set(now) and all(then.get(k, False if v is False else None) == v
                                                              for k, v in now.items())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("--episodes", type=int)
    parser.add_argument("--methods", nargs="+")
    parser.add_argument("--samples", type=int, default=20000)
    args = parser.parse_args()
    for name in (EPISODES_FILE, "setup.json", "methods.json"):
        if not (args.folder / name).exists():
            raise SystemExit(f"{args.folder} holds no {name}: not a run folder")
    from redsdf.envs.wbc import JOINTS
    from redsdf.experiments.wbc import _scene

    setup = json.dumps(json.loads((args.folder / "setup.json").read_text()), sort_keys=True)
    held = json.loads((args.folder / "methods.json").read_text())
    records = read_records(args.folder / EPISODES_FILE)
    first = min(seed for _, seed in records)
    chosen = [(m, s) for (m, s), r in sorted(records.items(), key=lambda item: (item[0][1], item[0][0]))
              if r["collision"] and (r.get("collision_detail") or {}).get("with") == "self"
              and (m in args.methods if args.methods else m != "none")
              and (args.episodes is None or s < first + args.episodes)]
    changed = sorted(m for m, _ in chosen if not _same_definition(resolved_methods([m])[m], held.get(m)))
    if changed:
        raise SystemExit(f"{', '.join(sorted(set(changed)))} defined otherwise now than in {args.folder}")
    env = _scene(setup)[0]
    body = env.body
    print("| method | seed | links | simulated depth (mm) | meshes apart (mm) | replayed alike |")
    print("|---|---:|---|---:|---:|---|")
    for method, seed in chosen:
        record = records[(method, seed)]
        detail = record["collision_detail"]
        q, again = replayed_q(setup, method, seed, record["steps"])
        full = env.held | dict(zip(JOINTS, q))
        q_body = np.clip([full[n] for n in body.joint_names], body.limits[:, 0], body.limits[:, 1])  # as the
        # controller reads a joint the motors carried a hair past its limit
        gap = mesh_gap(body, q_body, *detail["links"], args.samples)
        alike = again["collision_detail"] == detail and again["steps"] == record["steps"]
        print(f"| {method} | {seed} | {' - '.join(detail['links'])} | {detail['depth_m'] * 1e3:.3f} | "
              f"{gap * 1e3:.2f} | {'yes' if alike else 'no'} |", flush=True)


if __name__ == "__main__":
    main()
