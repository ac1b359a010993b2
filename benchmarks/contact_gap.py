"""How far apart the meshes were when the simulation reported a contact: the episodes of a whole-body or
shared-workspace run that ended in a contact of the robot with itself or with the table, replayed to that step.

    python benchmarks/contact_gap.py runs/wbc26 [--episodes 30] [--methods perlink-task ...] [--samples 20000]
    python benchmarks/contact_gap.py runs/hri26 --episodes 40

The simulation collides each link's convex pieces, which stand up to a few millimetres out of its meshes
(``benchmarks/collision_pieces.py``), so a contact at a hundredth of a millimetre between pieces may be a gap
between the meshes every distance model here is built from. For each episode of the run (its first N seeds with
``--episodes``; the methods given, else every method but none) that ended in a contact with the robot itself or
the table (not the person), the episode is played again from the run's set-up by the current code (refused if
the run's method definitions differ from the current ones, and flagged if the replay does not end in the same
contact), and the meshes compared before and after that step and at three configurations linearly between
(the contact came in one of the step's physics sub-steps): ``samples`` seeded surface points and the vertices of
each robot link, the signed exact distance of each to the other link (or the table's box), the smallest
(negative: they overlap). A robot moving fast at the contact moves millimetres within the step, and its joints
need not move linearly once the contact pushes back: read the closest gap with the speed beside it. Prints a
markdown table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import trimesh

from redsdf.experiments.methods import resolved_methods
from redsdf.experiments.store import holds_episodes, read_episodes


def link_points(body, poses: np.ndarray, link: str, samples: int) -> np.ndarray:
    """(samples + V, 3) metres, world: seeded surface samples and the vertices of ``link``'s mesh at ``poses``
    (L, 4, 4), the body's link poses."""
    k = list(body.link_names).index(link)
    mesh = body.links[k].as_mesh()
    points, _ = trimesh.sample.sample_surface(mesh, samples, seed=0)
    return np.concatenate([points, mesh.vertices]) @ poses[k, :3, :3].T + poses[k, :3, 3]


def mesh_gap(body, q: np.ndarray, a: str, b: str, samples: int) -> float:
    """Metres between the meshes of links a and b of ``body`` at q (body dof,), from seeded surface samples of
    both; negative where they overlap."""
    names, poses = list(body.link_names), body.link_poses(q)[0]
    return min(float(body.exact.query(link_points(body, poses, this, samples), poses,
                                      np.array([names.index(other)]))[0].min()) for this, other in ((a, b), (b, a)))


def table_gap(body, q: np.ndarray, link: str, table, samples: int) -> float:
    """Metres from the mesh of ``link`` of ``body`` at q (body dof,) to the table (a ``BoxField``); negative
    where they overlap."""
    import torch

    x = link_points(body, body.link_poses(q)[0], link, samples)
    return float(table.distance(torch.as_tensor(x, dtype=torch.float32), np.zeros(0))[0].min())


def replayed_q(run_episode, setup: str, method: str, seed: int, steps: int, start: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, dict]:
    """The controlled joints (the task's order) before and after step ``steps`` of an episode played again by
    ``run_episode`` (an experiment's; ``start`` the joints before its first step), and its record."""
    seen: list[np.ndarray] = [np.asarray(start, dtype=float)]
    record = run_episode(setup, method, seed, observer=lambda step, env, q: seen.append(np.array(q)))
    return seen[steps - 1], seen[steps], record


def gaps_over_step(env, table, detail: dict, before: np.ndarray, after: np.ndarray, samples: int) -> list[float]:
    """Metres between the contact's meshes (``detail``: a record's contact) at five configurations from ``before``
    to ``after`` (the task's joints; the contact came in one of the step's physics sub-steps), ``env``'s robot
    with its held joints."""
    body, gaps = env.body, []
    for share in np.linspace(0.0, 1.0, 5):
        full = env.held | dict(zip(env.joint_names, before + share * (after - before)))
        q = np.clip([full[n] for n in body.joint_names], body.limits[:, 0], body.limits[:, 1])  # as the controller
        # reads a joint the motors carried a hair past its limit
        gaps.append(table_gap(body, q, detail["links"][0], table, samples) if detail["with"] == "table"
                    else mesh_gap(body, q, *detail["links"], samples))
    return gaps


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
    for name in ("setup.json", "methods.json"):
        if not (args.folder / name).exists():
            raise SystemExit(f"{args.folder} holds no {name}: not a run folder")
    if not holds_episodes(args.folder):
        raise SystemExit(f"{args.folder} holds no episodes: not a run folder")
    values = json.loads((args.folder / "setup.json").read_text())
    setup = json.dumps(values, sort_keys=True)
    if "clips" in values:  # a shared-workspace run
        from redsdf.experiments import hri as experiment
        from redsdf.model.primitives import BoxField

        table = BoxField(values["task"]["table_centre"], values["task"]["table_half_extents"], "table")
    else:
        from redsdf.experiments import wbc as experiment
        table = None
    held = json.loads((args.folder / "methods.json").read_text())
    records = read_episodes(args.folder)
    first = min(seed for _, seed in records)
    chosen = [(m, s) for (m, s), r in sorted(records.items(), key=lambda item: (item[0][1], item[0][0]))
              if r["collision"] and (r.get("collision_detail") or {}).get("with") in ("self", "table")
              and (m in args.methods if args.methods else m != "none")
              and (args.episodes is None or s < first + args.episodes)]
    changed = sorted(m for m, _ in chosen
                     if not _same_definition(resolved_methods([m], experiment.parse_method)[m], held.get(m)))
    if changed:
        raise SystemExit(f"{', '.join(sorted(set(changed)))} defined otherwise now than in {args.folder}")
    env = experiment._scene(setup)[0]
    print("| method | seed | links | simulated depth (mm) | robot towards it (m/s) | meshes apart before / after the "
          "step (mm) | closest over the step (mm) | replayed alike |")
    print("|---|---:|---|---:|---:|---:|---:|---|")
    for method, seed in chosen:
        record = records[(method, seed)]
        detail = record["collision_detail"]
        before, after, again = replayed_q(experiment.run_episode, setup, method, seed, record["steps"], env.start_q)
        gaps = gaps_over_step(env, table, detail, before, after, args.samples)
        alike = again["collision_detail"] == detail and again["steps"] == record["steps"]
        print(f"| {method} | {seed} | {' - '.join(detail['links'])} | {detail['depth_m'] * 1e3:.3f} | "
              f"{detail['robot_speed_mps']:.2f} | {gaps[0] * 1e3:.2f} / {gaps[-1] * 1e3:.2f} | {min(gaps) * 1e3:.2f} | "
              f"{'yes' if alike else 'no'} |", flush=True)


if __name__ == "__main__":
    main()
