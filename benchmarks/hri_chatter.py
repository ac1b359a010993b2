"""Why a shared-workspace command chatters: the command along one control step of an episode, and where the
person's push turns over.

    python benchmarks/hri_chatter.py results/shared-workspace --method redsdf-cautious+implicit --seed 82 \
        --step 1250 --out docs/hri_seed82_flips.png

Plays the episode of ``--seed`` (the folder's set-up and clips: run the folder's command first if its clips are
not there) to control step ``--step``, then holds the controller's state there (its PID's memory) and the person
where they are, and evaluates the command at configurations on the line from that step's q to the next step's,
t = 0 at the one and 1 at the other (-0.25 to 1.25). A command that chatters from step to step goes from one sign
to the other along that line; where it does so in jumps, not along a slope, no linearisation of the pushes (the
implicit step's H) sees it coming. For each jump the script names the point of interest whose push direction
turned and the person's link nearest to it on either side (the exact mesh distance): a point crossing the surface
halfway between two of the person's links, where the nearest link and so the push's direction change at once.
"""

from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path

import numpy as np
import torch

from redsdf.atomic import atomic_path
from redsdf.control.apf import Controller
from redsdf.experiments import hri
from redsdf.geometry.articulated import ArticulatedDistance

TURN_DEG = 60.0  # a point's push direction turning this much between neighbouring t is a flip, not a slope
SIDE = 3  # samples either side of a flip whose nearest links are listed


class _Stop(Exception):
    """Ends the episode once the step after ``--step`` is reached."""


def held_state(setup: str, method: str, seed: int, step: int) -> tuple:
    """(controller copied at ``step``, q there (dof,), q one step later, the step's targets and observations)."""
    controller = hri._controller(setup, method)
    saved, controller_steps = {}, [0]

    def step_and_keep(q, targets, observed=None):
        if len(saved) == 0 and controller_steps[0] == step:
            saved.update(state=copy.deepcopy(controller), q=np.array(q), targets=targets, observed=observed)
        elif controller_steps[0] == step + 1:
            saved["next_q"] = np.array(q)
            raise _Stop
        controller_steps[0] += 1
        return Controller.step(controller, q, targets, observed=observed)

    controller.step = step_and_keep
    try:
        hri.run_episode(setup, method, seed)
    except _Stop:
        pass
    finally:
        del controller.step
    if "next_q" not in saved:
        raise SystemExit(f"seed {seed} of {method} ended before step {step + 1}")
    return saved["state"], saved["q"], saved["next_q"], saved["targets"], saved["observed"]


def along_step(setup: str, method: str, seed: int, step: int, samples: int = 61) -> dict:
    """The command and each pushed point's view of the person on the line between two steps' configurations."""
    env, _ = hri._scene(setup)
    state, q0, q1, targets, observed = held_state(setup, method, seed, step)
    human = next(o for o in state.obstacles if o.name == "human")
    field_q, pose = np.asarray(observed["human"][0]), np.asarray(observed["human"][1], dtype=np.float64)
    exact = ArticulatedDistance(env.human_body)
    poses = env.human_body.link_poses(field_q)[0]
    ts = np.linspace(-0.25, 1.25, samples)
    joint = int(np.argmax(np.abs(q1 - q0)))
    rows = {"t": ts, "joint": env.joint_names[joint], "command": [], "push": [], "push_explicit": [],
            "distance": [], "direction": [], "link": []}
    for t in ts:
        q = q0 + t * (q1 - q0)
        implicit = Controller.step(copy.deepcopy(state), q, targets, observed=observed)
        explicit_controller = copy.deepcopy(state)
        explicit_controller.implicit = False
        explicit = Controller.step(explicit_controller, q, targets, observed=observed)
        rows["command"].append(implicit.qdot[joint])
        rows["push"].append(implicit.parts["human"][joint])
        rows["push_explicit"].append(explicit.parts["human"][joint])
        points = state.kinematics(q)[human.points][0].double().numpy()  # (P, 3) metres, the robot's base frame
        local = (points - pose[:3, 3]) @ pose[:3, :3]
        d, g = human.field.distance(torch.from_numpy(local).float(), field_q)
        rows["distance"].append(d.numpy())
        rows["direction"].append(g.numpy() / np.linalg.norm(g.numpy(), axis=1, keepdims=True))
        rows["link"].append(exact.query(local, poses, np.arange(len(env.human_body.link_names)))[2])
    rows["flips"] = flips(rows, state.repulsion.kappa if human.repulsion is None else human.repulsion.kappa,
                          env.human_body.link_names)
    return rows


def flips(rows: dict, kappa: float, link_names) -> list[dict]:
    """Where a point within kappa (metres) turns its push by more than TURN_DEG between neighbouring t."""
    found = []
    for k in range(1, len(rows["t"])):
        before, after = rows["direction"][k - 1], rows["direction"][k]
        turn = np.degrees(np.arccos(np.clip((before * after).sum(axis=1), -1.0, 1.0)))
        for p in np.flatnonzero((turn > TURN_DEG) & (rows["distance"][k] < kappa)):
            first, last = max(0, k - 1 - SIDE), min(len(rows["t"]) - 1, k + SIDE)
            found.append({"t": float(rows["t"][k]), "point": int(p), "turn_deg": float(turn[p]),
                          "distance_m": float(rows["distance"][k][p]),
                          "links": [link_names[rows["link"][j][p]] for j in range(first, last + 1)]})
    return found


def plot(rows: dict, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.2))
    ax.plot(rows["t"], rows["push_explicit"], color="0.6", label="the person's push, before the implicit step")
    ax.plot(rows["t"], rows["push"], color="tab:orange", label="the person's push, after it")
    ax.plot(rows["t"], rows["command"], color="tab:blue", lw=2, label="the command")
    for flip in rows["flips"]:
        ax.axvline(flip["t"], color="tab:red", lw=0.8, alpha=0.6)
    for x in (0.0, 1.0):
        ax.axvline(x, color="k", lw=1, ls=":")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("t: the configuration q(step) + t (q(step + 1) - q(step))")
    ax.set_ylabel(f"{rows['joint']} (rad/s)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format=path.suffix.lstrip(".") or "png")
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=Path, help="a shared-workspace run folder (its setup.json and clips)")
    parser.add_argument("--method", required=True)
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--step", type=int, required=True, help="the control step (0 = the first)")
    parser.add_argument("--out", type=Path, help="the picture (PNG)")
    args = parser.parse_args()
    setup_file = args.folder / "setup.json"
    if not setup_file.is_file():
        raise SystemExit(f"{args.folder}: no setup.json (not a run folder of `redsdf hri`)")
    values = json.loads(setup_file.read_text())
    clips = Path(values["clips"].get("generated", ""))
    if "generated" in values["clips"] and not clips.is_dir():
        raise SystemExit(f"{clips}: the folder's clips are not there; run the folder's command to make them")
    torch.set_num_threads(values["threads"])
    rows = along_step(json.dumps(values, sort_keys=True), args.method, args.seed, args.step)
    print(f"{args.method}, seed {args.seed}, from step {args.step} to {args.step + 1} ({rows['joint']}): "
          f"command {rows['command'][10]:+.3f} at t = 0, {rows['command'][50]:+.3f} at t = 1 rad/s")
    for flip in rows["flips"]:
        print(f"  t {flip['t']:+.3f}: point {flip['point']} at {flip['distance_m'] * 1000:.0f} mm, its push turned "
              f"{flip['turn_deg']:.0f} deg; nearest links around it: {' '.join(flip['links'])}")
    if args.out:
        plot(rows, args.out, f"{args.method}, seed {args.seed}: the command between steps {args.step} and "
                             f"{args.step + 1}; red: a point's push turning over")


if __name__ == "__main__":
    main()
