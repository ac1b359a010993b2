"""Synthetic motion capture for the BVH import: walking past (back and forth), turning on the spot and swinging the
arms, written as BVH files of a CMU-named or a Mixamo-named skeleton (T-pose rest, centimetres, y up, facing +z),
and the retargeting's bone-direction error measured on any BVH files.

    python benchmarks/bvh_motions.py write --out runs/bvh-synthetic [--seconds 32] [--fps 60]
    python benchmarks/bvh_motions.py measure FILE_OR_DIR... [--joint-map JSON] [--json FILE]
    python benchmarks/bvh_motions.py picture CLIP_DIR --out PNG

The motions are built from joint angles of everyday movement, not recorded: a gait cycle of 1.1 s at 1.25 m/s
(hip flexion +25 to -10 degrees, the knee's stance bump of 15 and swing peak of 60, the ankle's push-off, the
pelvis bobbing 2.5 cm and turning 4 degrees, the arms swinging against the legs), turns stepped on the spot, and
arm swings, reaches and waves up to 160 degrees of shoulder flexion. ``measure`` imports each file as
``redsdf clips --bvh`` does and prints, per file, the mean, 95th percentile and largest angle between each of the
default human's bones and the recorded one (the report of ``redsdf.motion.retarget``), and the clamped joints.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from redsdf.motion.bvh import load_bvhio

GAIT_PERIOD = 1.1  # s, a cadence of 109 steps a minute
WALK_SPEED = 125.0  # cm/s


def _rx(d):
    return Rotation.from_euler("x", np.reshape(d, (-1, 1)), degrees=True)


def _ry(d):
    return Rotation.from_euler("y", np.reshape(d, (-1, 1)), degrees=True)


def _rz(d):
    return Rotation.from_euler("z", np.reshape(d, (-1, 1)), degrees=True)


def _bump(phase, centre, width):
    """A smooth bump of height 1 at ``centre`` on the gait cycle's phase (0..1, wrapping)."""
    gap = (phase - centre + 0.5) % 1.0 - 0.5
    return np.exp(-((gap / width) ** 2))


def _ease(t, start, end):
    """0 before ``start``, 1 after ``end``, a raised cosine between (seconds)."""
    s = np.clip((t - start) / max(end - start, 1e-9), 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * s)


def skeleton(naming: str) -> tuple:
    """(name, offset cm, children) of a person 1.75 m tall, T-pose rest: the left arm along +x, facing +z."""
    def limb(side, sign, parts):
        return [(n.format(s=side), (sign * o[0], o[1], o[2]), limb(side, sign, k)) for n, o, k in parts]

    if naming == "cmu":
        leg = [("{s}UpLeg", (9, -7, 0), [("{s}Leg", (0, -43, 0), [("{s}Foot", (0, -42, 0),
                                                                [("{s}ToeBase", (0, -7, 13), [])])])])]
        arm = [("{s}Shoulder", (2, 17, 0), [("{s}Arm", (15, 1, 0), [("{s}ForeArm", (28, 0, 0), [
            ("{s}Hand", (25, 0, 0), [("{s}FingerBase", (8, 0, 0), [])])])])])]
        spine = [("LowerBack", (0, 0, 0), [("Spine", (0, 13, -1), [("Spine1", (0, 14, 0), [
            ("Neck", (0, 20, 1), [("Neck1", (0, 5, 0), [("Head", (0, 6, 1), [])])])]
            + limb("Left", 1, arm) + limb("Right", -1, arm))])])]
        return ("Hips", (0, 0, 0), [("LHipJoint", (0, 0, 0), limb("Left", 1, leg)),
                                    ("RHipJoint", (0, 0, 0), limb("Right", -1, leg))] + spine)
    leg = [("{s}UpLeg", (9, -6, 0), [("{s}Leg", (0, -43, 0), [("{s}Foot", (0, -42, 0), [
        ("{s}ToeBase", (0, -7, 12), [("{s}Toe_End", (0, 0, 6), [])])])])])]
    arm = [("{s}Shoulder", (5, 11, 0), [("{s}Arm", (11, 0, 0), [("{s}ForeArm", (27, 0, 0), [
        ("{s}Hand", (25, 0, 0), [("{s}HandMiddle1", (9, 0, 0), [])])])])])]
    tree = ("Hips", (0, 0, 0), [("Spine", (0, 9, 0), [("Spine1", (0, 11, 0), [("Spine2", (0, 12, 0), [
        ("Neck", (0, 15, 1), [("Head", (0, 9, 2), [("HeadTop_End", (0, 18, 0), [])])])]
        + limb("Left", 1, arm) + limb("Right", -1, arm))])])] + limb("Left", 1, leg) + limb("Right", -1, leg))

    def prefixed(node):
        return "mixamorig:" + node[0], node[1], [prefixed(k) for k in node[2]]
    return prefixed(tree)


def _gait(phase, stride):
    """Sagittal joint angles (degrees) of one leg and its opposite arm over the gait cycle's ``phase`` (heel
    strike at 0), the leg's by ``stride`` (1 walking, less for the short steps of a turn)."""
    hip = stride * (7.5 + 17.5 * np.cos(2 * np.pi * phase))
    knee = 3 + stride * (15 * _bump(phase, 0.15, 0.08) + 57 * _bump(phase, 0.72, 0.12))
    ankle = stride * (10 * _bump(phase, 0.45, 0.12) - 18 * _bump(phase, 0.63, 0.06))
    arm = stride * (4 + 16 * np.cos(2 * np.pi * (phase + 0.5)))
    elbow = 18 + stride * 10 * (1 + np.cos(2 * np.pi * (phase + 0.5)))
    return hip, knee, ankle, arm, elbow


class Motion:
    """Joint angles over time: the root's path and heading, and per-frame anatomical angles (degrees)."""

    def __init__(self, frames: int):
        self.position = np.zeros((frames, 3))  # cm, the hips (in height: below where they are standing)
        self.heading = np.zeros(frames)  # degrees about +y
        self.angles = {k: np.zeros(frames) for k in (
            "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle", "l_arm", "r_arm", "l_abduct", "r_abduct",
            "l_elbow", "r_elbow", "spine_bend", "spine_turn", "head_turn", "head_nod", "pelvis_turn", "pelvis_tilt")}
        self.angles["l_abduct"][:] = self.angles["r_abduct"][:] = 8.0  # arms hang a little out from the sides
        self.angles["l_elbow"][:] = self.angles["r_elbow"][:] = 15.0

    def step(self, k: int, phase: float, stride: float) -> None:
        """Frame ``k``'s legs and arms at gait ``phase`` (the right side half a cycle later)."""
        a = self.angles
        for side, p in (("l", phase), ("r", phase + 0.5)):
            hip, knee, ankle, arm, elbow = _gait(p % 1.0, stride)
            a[f"{side}_hip"][k], a[f"{side}_knee"][k], a[f"{side}_ankle"][k] = hip, knee, ankle
            a[f"{side}_arm"][k], a[f"{side}_elbow"][k] = arm, elbow
        a["pelvis_turn"][k] = 4 * stride * np.sin(2 * np.pi * phase)
        a["spine_turn"][k] = -0.6 * a["pelvis_turn"][k]
        self.position[k, 1] = -2.5 * stride * (0.5 + 0.5 * np.cos(4 * np.pi * (phase - 0.1)))


def walk_past(seconds: float, fps: float) -> Motion:
    """Back and forth along a 4 m path, turning at each end, an odd number of passes: it ends at the far end."""
    frames = int(round(seconds * fps))
    motion = Motion(frames)
    t = np.arange(frames) / fps
    walk, turn = 400.0 / WALK_SPEED + 0.5, 1.6  # seconds per pass (easing in and out) and per turn
    unit = walk + turn
    passes = max(1, int((seconds + turn) // unit))
    passes -= 1 - passes % 2
    position, heading, phase = np.zeros(3), 0.0, 0.0
    for k, now in enumerate(t):
        done = int(now // unit)
        cycle = now - done * unit
        standing = done >= passes or (done == passes - 1 and cycle > walk)
        turning = not standing and cycle > walk
        if turning:
            heading = 180.0 * (done + _ease(cycle, walk, unit))
            speed = 15.0
        else:
            speed = 0.0 if standing else WALK_SPEED * _ease(cycle, 0.0, 0.5) * (1 - _ease(cycle, walk - 0.5, walk))
        phase += (0.0 if standing else 1.0) / (GAIT_PERIOD * fps)
        position += speed / fps * np.array([np.sin(np.radians(heading)), 0.0, np.cos(np.radians(heading))])
        motion.step(k, phase, 0.0 if standing else (0.4 if turning else max(speed / WALK_SPEED, 0.3)))
        motion.position[k, [0, 2]] = position[[0, 2]]
        motion.heading[k] = heading
        motion.angles["head_turn"][k] = 15 * np.sin(2 * np.pi * now / 7.0)  # glancing about
    return motion


def turning(seconds: float, fps: float) -> Motion:
    """Standing, turning on the spot by 90 degrees to one side and back, 120 to the other and back, a full turn."""
    frames = int(round(seconds * fps))
    motion = Motion(frames)
    plan = [(2.0, 0.0), (1.6, 90.0), (1.5, 90.0), (1.6, 0.0), (1.0, 0.0), (2.0, -120.0), (1.5, -120.0), (2.0, 0.0),
            (1.5, 0.0), (4.0, 360.0), (2.0, 360.0)]
    times = np.cumsum([0.0] + [d for d, _ in plan])
    goals = [0.0] + [g for _, g in plan]
    phase = 0.0
    for k in range(frames):
        now = (k / fps) % times[-1]
        i = min(int(np.searchsorted(times, now, side="right")) - 1, len(plan) - 1)
        heading = goals[i] + (goals[i + 1] - goals[i]) * _ease(now, times[i], times[i + 1])
        moving = goals[i + 1] != goals[i]
        phase += (2.0 if moving else 0.0) / (GAIT_PERIOD * fps)  # quick short steps
        motion.step(k, phase, 0.35 if moving else 0.0)
        motion.heading[k] = heading
        progress = np.clip((now - times[i]) / (times[i + 1] - times[i]), 0, 1)
        lead = np.clip(0.25 * (goals[i + 1] - goals[i]), -40, 40)  # the head looks into the turn
        motion.angles["head_turn"][k] = lead * np.sin(np.pi * progress)
    return motion


def arm_swings(seconds: float, fps: float) -> Motion:
    """Standing: arms swinging forward and back, both raised overhead, reaching forward with a stoop, waving."""
    frames = int(round(seconds * fps))
    motion = Motion(frames)
    a = motion.angles
    t = np.arange(frames) / fps
    cycle = t % 16.0
    swing = _ease(cycle, 0.0, 0.5) * (1 - _ease(cycle, 4.0, 4.5))
    a["l_arm"] += swing * 45 * np.sin(2 * np.pi * t / 1.2) + swing * 20
    a["r_arm"] += -swing * 45 * np.sin(2 * np.pi * t / 1.2) + swing * 20
    raised = _ease(cycle, 4.5, 5.5) * (1 - _ease(cycle, 7.0, 8.0))
    a["l_arm"] += 160 * raised
    a["r_arm"] += 160 * raised
    a["head_nod"] += -15 * raised
    reach = _ease(cycle, 8.0, 9.0) * (1 - _ease(cycle, 10.5, 11.5))
    a["r_arm"] += 85 * reach
    a["r_elbow"] -= 10 * reach
    a["spine_bend"] += 25 * reach
    a["head_nod"] += 20 * reach
    a["pelvis_tilt"] += 10 * reach  # the pelvis tips forward as the trunk leans in, the legs stay upright
    a["l_hip"] -= 10 * reach
    a["r_hip"] -= 10 * reach
    wave = _ease(cycle, 12.0, 12.6) * (1 - _ease(cycle, 15.0, 15.6))
    a["l_abduct"] += 100 * wave
    a["l_elbow"] += wave * (60 + 30 * np.sin(2 * np.pi * t / 0.8))
    a["head_turn"] += 25 * wave
    motion.position[:, 1] = -3 * reach
    return motion


MOTIONS = {"walk-past": walk_past, "turning": turning, "arm-swings": arm_swings}


def local_rotations(motion: Motion, naming: str) -> dict[str, np.ndarray]:
    """Per joint (without a name prefix), (T, 4) quaternions (x, y, z, w) of its BVH rotation for ``motion``."""
    a = motion.angles
    spine, chest = ("Spine", "Spine1") if naming == "cmu" else ("Spine1", "Spine2")
    out = {"Hips": _ry(motion.heading + a["pelvis_turn"]) * _rx(a["pelvis_tilt"]),
           spine: _rx(a["spine_bend"] * 0.6) * _ry(a["spine_turn"] * 0.5),
           chest: _rx(a["spine_bend"] * 0.4) * _ry(a["spine_turn"] * 0.5),
           "Head": _ry(a["head_turn"]) * _rx(a["head_nod"])}
    for side, s, sign in (("Left", "l", 1.0), ("Right", "r", -1.0)):
        # the arm hangs from the T-pose about the forward axis, swings forward about the lateral one
        out[f"{side}Arm"] = _rx(-a[f"{s}_arm"]) * _rz(-sign * (80.0 - a[f"{s}_abduct"]))
        out[f"{side}ForeArm"] = _ry(-sign * a[f"{s}_elbow"])
        out[f"{side}UpLeg"] = _rx(-a[f"{s}_hip"]) * _rz(sign * 3.0)
        out[f"{side}Leg"] = _rx(a[f"{s}_knee"])
        out[f"{side}Foot"] = _rx(-a[f"{s}_ankle"])
    return {k: v.as_quat() for k, v in out.items()}


def write_motion(path: Path, tree: tuple, motion: Motion, naming: str, fps: float) -> Path:
    """``motion`` on the skeleton ``tree`` as a BVH file, through bvhio."""
    bvhio = load_bvhio()
    from pyglm import glm
    from SpatialTransform import Pose

    rotations = local_rotations(motion, naming)
    frames = len(motion.heading)
    leg = next(k for k in tree[2] if "UpLeg" in k[0] or "HipJoint" in k[0])
    drop = -leg[1][1]
    while leg[2]:  # the hips' height standing: down the left leg to the ball of the foot, on the floor
        leg = leg[2][0]
        drop -= leg[1][1]
    hips = motion.position + [0.0, drop, 0.0]
    identity = np.tile([0.0, 0.0, 0.0, 1.0], (frames, 1))

    def build(node, root: bool):
        name, offset, kids = node
        joint = bvhio.BvhJoint(name, glm.vec3(*offset))
        joint.Channels = (["Xposition", "Yposition", "Zposition"] if root else []) + [
            "Zrotation", "Xrotation", "Yrotation"]
        quats = rotations.get(name.split(":")[-1], identity)
        positions = hips if root else np.tile(offset, (frames, 1))
        joint.Keyframes = [Pose(glm.vec3(*p), glm.quat(w, x, y, z)) for p, (x, y, z, w) in zip(positions, quats)]
        joint.Children = [build(k, False) for k in kids]
        if not kids:
            joint.EndSite = glm.vec3(*(np.asarray(offset, float) * 5 / np.linalg.norm(offset)))
        return joint

    path.parent.mkdir(parents=True, exist_ok=True)
    bvhio.writeBvh(str(path), bvhio.BvhContainer(build(tree, True), frames, 1.0 / fps), percision=6)
    return path


def write(args) -> None:
    for naming in ("cmu", "mixamo"):
        for name, make in MOTIONS.items():
            path = write_motion(Path(args.out) / f"{name}-{naming}.bvh", skeleton(naming), make(args.seconds, args.fps),
                                naming, args.fps)
            print(path)


def measure(args) -> None:
    from redsdf.geometry.articulated import load_articulated
    from redsdf.motion.bvh import read_joint_map
    from redsdf.motion.retarget import import_bvh

    body = load_articulated("human")
    joint_map = read_joint_map(args.joint_map) if args.joint_map else None
    files = [f for s in args.files for f in (sorted(Path(s).glob("*.bvh")) if Path(s).is_dir() else [Path(s)])]
    results = {}
    for file in files:
        clip, report = import_bvh(file, joint_map=joint_map, body=body)
        results[file.name] = report.to_dict()
        errors = report.bone_error_deg
        print(f"\n{file.name}: {report.frames} frames at 30 Hz from {report.source_fps:.0f} Hz, {report.joint_map} "
              f"names, reference {report.reference}, scale {report.scale:.4g} m/unit")
        print("| bone | mean | 95th | max |\n| --- | --- | --- | --- |")
        for link, (mean, p95, most) in errors.items():
            print(f"| {link} | {mean:.2f} | {p95:.2f} | {most:.2f} |")
        every = np.array(list(errors.values()))
        print(f"all bones: mean {every[:, 0].mean():.2f}, worst mean {every[:, 0].max():.2f}, "
              f"worst max {every[:, 2].max():.2f} degrees; clamped: {report.clamped or 'none'}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))


def picture(args) -> None:
    """Nine frames of each clip in a folder, side and top views of the shared-workspace scene, and the lowest
    sole's height above the floor over all frames."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from redsdf.geometry.articulated import load_articulated
    from redsdf.motion.clip import read_clips
    from redsdf.motion.retarget import RetargetConfig

    body = load_articulated("human")
    clips = read_clips(args.clips)
    vertices = [link.vertices[::5] for link in body.links]
    feet = [body.link_names.index(n) for n in ("left_foot", "right_foot")]
    scene = RetargetConfig().scene
    low = np.subtract(scene.table_centre, scene.table_half_extents)
    high = np.add(scene.table_centre, scene.table_half_extents)
    fig, axes = plt.subplots(len(clips), 2, figsize=(11, 3.6 * len(clips)), squeeze=False)
    for row, (name, clip) in enumerate(clips):
        poses = clip.root.astype(np.float64)[:, None] @ body.link_poses(clip.q)
        soles = np.min([np.einsum("tab,vb->tva", poses[:, j, :3, :3], vertices[j])[..., 2].min(axis=1)
                        + poses[:, j, 2, 3] for j in feet], axis=0)
        print(f"{name}: lowest sole above the floor: median {np.median(soles):.3f} m, from {soles.min():.3f} to "
              f"{soles.max():.3f} m")
        for i, k in enumerate(np.linspace(0, clip.frames - 1, 9).astype(int)):
            points = np.concatenate([v @ poses[k, j, :3, :3].T + poses[k, j, :3, 3] for j, v in enumerate(vertices)])
            for ax, (a, b) in zip(axes[row], ((0, 2), (0, 1))):
                ax.scatter(points[:, a], points[:, b], s=0.1, color=plt.cm.viridis(i / 8), rasterized=True)
        for ax, (a, b), view in zip(axes[row], ((0, 2), (0, 1)), ("side, x-z", "top, x-y")):
            ax.add_patch(plt.Rectangle((low[a], low[b]), high[a] - low[a], high[b] - low[b], fill=False, color="k"))
            ax.plot([0], [0], "r^", ms=9, label="robot")
            ax.set_aspect("equal")
            ax.set_title(f"{name} ({view}; 9 frames, dark to light)", fontsize=9)
            ax.set_xlabel("m")
    fig.tight_layout()
    fig.savefig(args.out, dpi=80)
    print(args.out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    w = commands.add_parser("write", help="write the synthetic motions as BVH files")
    w.add_argument("--out", required=True)
    w.add_argument("--seconds", type=float, default=32.0)
    w.add_argument("--fps", type=float, default=60.0)
    w.set_defaults(run=write)
    m = commands.add_parser("measure", help="import BVH files and print their bone-direction errors")
    m.add_argument("files", nargs="+")
    m.add_argument("--joint-map")
    m.add_argument("--json")
    m.set_defaults(run=measure)
    pic = commands.add_parser("picture", help="draw clips in the shared-workspace scene")
    pic.add_argument("clips", help="a folder of clips")
    pic.add_argument("--out", required=True, help="the PNG")
    pic.set_defaults(run=picture)
    args = parser.parse_args()
    args.run(args)


if __name__ == "__main__":
    main()
