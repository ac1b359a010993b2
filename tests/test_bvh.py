"""BVH motion capture onto the default human: bone directions of CMU and Mixamo skeletons with known joint angles,
the clip -> BVH -> clip round trip, clamping to the body's limits, bad files, and the clips command end to end."""

import json
import logging

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from conftest import assert_close
from redsdf.cli import main
from redsdf.errors import InputError
from redsdf.geometry.articulated import load_articulated
from redsdf.motion.bvh import bone_tips, load_bvhio, read_bvh, resampled_frames, write_bvh
from redsdf.motion.clip import Clip, read_clip
from redsdf.motion.retarget import RetargetConfig, import_bvh

# Skeletons in centimetres, y up, facing +z in their T-pose rest (the left arm along +x), written as
# (name, offset, children); a joint without children ends in an end site 5 cm further on.
LEG = [("{s}UpLeg", (9, -6, 0), [("{s}Leg", (0, -42, 0), [("{s}Foot", (0, -41, 0),
                                                            [("{s}ToeBase", (0, -7, 13), [])])])])]
ARM = [("{s}Shoulder", (4, 10, 0), [("{s}Arm", (13, 0, 0), [("{s}ForeArm", (27, 0, 0), [
    ("{s}Hand", (26, 0, 0), [("{s}Finger", (9, 0, 0), [])])])])])]


def _side(parts, side: str, sign: float):
    return [(name.format(s=side), (sign * o[0], o[1], o[2]), _side(kids, side, sign)) for name, o, kids in parts]


def _limbs(parts):
    return _side(parts, "Left", 1.0) + _side(parts, "Right", -1.0)


CMU = ("Hips", (0, 0, 0), [("LHipJoint", (0, 0, 0), _side(LEG, "Left", 1.0)),
                           ("RHipJoint", (0, 0, 0), _side(LEG, "Right", -1.0)),
                           ("LowerBack", (0, 0, 0), [("Spine", (0, 14, 0), [("Spine1", (0, 14, 0), [
                               ("Neck", (0, 16, 0), [("Neck1", (0, 6, 0), [("Head", (0, 6, 1), [])])])]
                               + _limbs(ARM))])])])


def _prefixed(tree, prefix: str):
    name, offset, kids = tree
    return prefix + name, offset, [_prefixed(k, prefix) for k in kids]


MIXAMO = _prefixed(("Hips", (0, 0, 0), [("Spine", (0, 10, 0), [("Spine1", (0, 12, 0), [
    ("Spine2", (0, 14, 0), [("Neck", (0, 12, 0), [("Head", (0, 10, 2), [])])] + _limbs(ARM))])])] + _limbs(LEG)),
    "mixamorig:")


def write_skeleton_bvh(path, tree, frames: list[dict], fps: float = 30.0):
    """A BVH of ``tree`` with, per frame, {joint: (z, x, y) degrees} and the root's {'position': (x, y, z)} cm."""
    order: list[str] = []
    lines = ["HIERARCHY"]

    def joint(node, depth: int, root: bool):
        name, offset, kids = node
        order.append(name)
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if root else 'JOINT'} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {offset[0]} {offset[1]} {offset[2]}")
        channels = "6 Xposition Yposition Zposition" if root else "3"
        lines.append(f"{pad}  CHANNELS {channels} Zrotation Xrotation Yrotation")
        for kid in kids:
            joint(kid, depth + 1, False)
        if not kids:
            end = np.asarray(offset, dtype=float) * 5 / max(np.linalg.norm(offset), 1e-9)
            lines.append(f"{pad}  End Site")
            lines.append(pad + "  {")
            lines.append(f"{pad}    OFFSET {end[0]:.4f} {end[1]:.4f} {end[2]:.4f}")
            lines.append(pad + "  }")
        lines.append(pad + "}")

    joint(tree, 0, True)
    lines += ["MOTION", f"Frames: {len(frames)}", f"Frame Time: {1 / fps:.8f}"]
    for frame in frames:
        values = list(frame.get("position", (0.0, 95.0, 0.0)))
        for name in order:
            values += list(frame.get(name, (0.0, 0.0, 0.0)))
        lines.append(" ".join(f"{v:.6f}" for v in values))
    path.write_text("\n".join(lines) + "\n")
    return path


def poses(prefix: str = "") -> list[dict]:
    """Frames of known joint angles (z, x, y) in degrees: the rest pose, then arms lowered and bent at the elbows,
    a hip flexed with its knee bent, a foot pitched, the trunk bent, the head turned, the whole body turning and
    walking."""
    frames = [{}]
    for k in range(1, 5):
        s = k / 4
        frames.append({"position": (8.0 * k, 95.0 - 3 * s, 5.0 * k), "Hips": (0.0, 0.0, 25.0 * s),
                       "Spine": (0.0, 12.0 * s, 0.0), "Spine1": (4.0 * s, 0.0, 8.0 * s),
                       "Head": (0.0, -10.0 * s, 20.0 * s), "LeftArm": (-70.0 * s, 0.0, 10.0 * s),
                       "LeftForeArm": (0.0, 0.0, -60.0 * s), "RightArm": (75.0 * s, 20.0 * s, 0.0),
                       "RightForeArm": (0.0, 0.0, 45.0 * s), "LeftHand": (10.0 * s, 0.0, 0.0),
                       "LeftUpLeg": (0.0, -35.0 * s, 0.0), "LeftLeg": (0.0, 55.0 * s, 0.0),
                       "LeftFoot": (0.0, -15.0 * s, 0.0), "RightUpLeg": (5.0 * s, 20.0 * s, 0.0),
                       "RightLeg": (0.0, 10.0 * s, 0.0)})
    rename = {"Spine": "Spine1", "Spine1": "Spine2"} if prefix else {}
    return [{(k if k == "position" else prefix + rename.get(k, k)): v for k, v in f.items()} for f in frames]


@pytest.fixture(scope="module")
def human():
    return load_articulated("human")


bvhio = load_bvhio()


def _source_bones(path, bones: dict[str, tuple[str, str]]) -> dict[str, np.ndarray]:
    """Per bone (start joint, end joint), (T, 3) unit directions from bvhio's own poses, turned into the clip's
    world: the file's forward z to x, its left x to y, its up y to z."""
    root = bvhio.readAsHierarchy(str(path))
    joints = {j.Name: j for j, _, _ in root.layout()}
    frames = len(root.Keyframes)
    out = {}
    for link, (start, end) in bones.items():
        d = []
        for frame in range(frames):
            root.loadPose(frame)
            d.append(np.array(joints[end].PositionWorld) - np.array(joints[start].PositionWorld))
        d = np.array(d)[:, [2, 0, 1]]
        out[link] = d / np.linalg.norm(d, axis=1, keepdims=True)
    return out


def _body_bones(body, clip: Clip) -> dict[str, np.ndarray]:
    """Per segment link, (T, 3) unit directions of the default human's bone in the clip's world: joint to joint,
    or to its bone tip for the hands and feet."""
    chain = body.chain
    poses = clip.root.astype(np.float64)[:, None] @ body.base @ chain.forward(
        torch.from_numpy(clip.q.astype(np.float64))).numpy()
    tips = bone_tips(body)
    ends = {"middle_abdomen": "middle_thoracic_Z", "middle_thorax": "middle_cervical_Z"}
    for side in ("left", "right"):
        ends.update({f"{side}_upperarm": f"{side}_elbow_Z", f"{side}_lowerarm": f"{side}_wrist_Z",
                     f"{side}_upperleg": f"{side}_knee_Z", f"{side}_lowerleg": f"{side}_ankle_Z"})
    out = {}
    for link in list(ends) + [f"{s}_{p}" for s in ("left", "right") for p in ("hand", "foot")]:
        local = chain.joints[ends[link]].origin[:3, 3] if link in ends else tips[link]
        d = poses[:, chain.link_index[link], :3, :3] @ local
        out[link] = d / np.linalg.norm(d, axis=1, keepdims=True)
    return out


def _walk(tree):
    yield tree
    for kid in tree[2]:
        yield from _walk(kid)


def _find(tree, name: str):
    return next((node for node in _walk(tree) if node[0] == name), None)


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


@pytest.mark.parametrize("tree,prefix,naming", [(CMU, "", "cmu"), (MIXAMO, "mixamorig:", "mixamo")])
def test_known_angles_import_to_the_recorded_bone_directions(tmp_path, human, tree, prefix, naming):
    path = write_skeleton_bvh(tmp_path / f"{naming}.bvh", tree, poses(prefix))
    clip, report = import_bvh(path, body=human)
    assert report.joint_map == naming and report.reference == "rest pose" and clip.frames == 5
    p = prefix
    spine, chest = ("Spine1", "Spine2") if prefix else ("Spine", "Spine1")
    bones = {"middle_abdomen": (f"{p}Hips", f"{p}{spine}"), "middle_thorax": (f"{p}{spine}", f"{p}Neck")}
    for side, s in (("left", "Left"), ("right", "Right")):
        bones.update({f"{side}_upperarm": (f"{p}{s}Arm", f"{p}{s}ForeArm"),
                      f"{side}_lowerarm": (f"{p}{s}ForeArm", f"{p}{s}Hand"),
                      f"{side}_hand": (f"{p}{s}Hand", f"{p}{s}Finger"),
                      f"{side}_upperleg": (f"{p}{s}UpLeg", f"{p}{s}Leg"),
                      f"{side}_lowerleg": (f"{p}{s}Leg", f"{p}{s}Foot"),
                      f"{side}_foot": (f"{p}{s}Foot", f"{p}{s}ToeBase")})
    recorded, posed = _source_bones(path, bones), _body_bones(human, clip)
    for link in bones:
        error = _angle(recorded[link], posed[link])
        assert error.max() < 2.0, f"{link}: bone direction {error.round(2)} degrees off the recorded one"
    assert max(v[2] for v in report.bone_error_deg.values()) < 2.0, report.bone_error_deg
    # the head twisted as the recorded head: about the head's bone (as in the rest pose), its forward axis (x) where
    # the file's head faces (its z); the head's rotation the product of the known ones from the root down
    chain = human.chain
    links = clip.root.astype(np.float64)[:, None] @ human.base @ chain.forward(
        torch.from_numpy(clip.q.astype(np.float64))).numpy()
    head = links[:, chain.link_index["middle_head"], :3, :3]
    neck = np.sum([o for n, o, _ in _walk(tree) if n in (p + "Neck1", p + "Head")], axis=0)
    top = np.asarray(_find(tree, p + "Head")[1], dtype=float)
    rest_bone = (neck + 5 * top / np.linalg.norm(top))[[2, 0, 1]]  # neck to the head's end site, the rest pose
    bone_in_head = head[0].T @ (rest_bone / np.linalg.norm(rest_bone))
    path_down = [n for n in ("Hips", "LowerBack", "Spine", "Spine1", "Spine2", "Neck", "Neck1", "Head")
                 if _find(tree, p + n)]
    for frame, angles in enumerate(poses(prefix)):
        turn = np.eye(3)
        for name in path_down:
            turn = turn @ Rotation.from_euler("ZXY", angles.get(p + name, (0, 0, 0)), degrees=True).as_matrix()
        bone = head[frame] @ bone_in_head
        across = [v - (v @ bone) * bone for v in (head[frame, :, 0], (turn @ [0.0, 0.0, 1.0])[[2, 0, 1]])]
        error = _angle(*(v / np.linalg.norm(v) for v in across))
        assert error < 2.0, f"frame {frame}: the head is twisted {error:.2f} degrees off the recorded head"
    # the pelvis turned by the recorded 25 degrees about the vertical, walking 5 cm along z and 8 along x per frame
    heading = np.degrees(np.arctan2(clip.root[-1, 1, 0], clip.root[-1, 0, 0]))
    assert abs(heading - 25.0) < 0.5
    hips = clip.root[:, :3, :3] @ np.array([0.023, 0.0, -0.1]) + clip.root[:, :3, 3]  # the body's hip centre
    assert_close((hips[-1] - hips[0]) / report.scale, [4 * 5.0, 4 * 8.0, -3.0], 0.05, "the hips' path, file units")


def test_height_ratio_scales_the_root_path(tmp_path, human):
    path = write_skeleton_bvh(tmp_path / "cmu.bvh", CMU, poses())
    _, report = import_bvh(path, body=human)
    # ankles to neck: legs 42 + 41, hip joints to the Hips 6 below, spine 14 + 14 + 16 cm; the body's 1.4546 m
    assert_close(report.scale, 1.4546 / (83 + 6 + 44), 2e-4, "metres per centimetre")


def _smooth_clip(body, frames: int = 40) -> Clip:
    """A clip that moves every joint smoothly through a quarter of its range, the root turning and travelling."""
    t = np.arange(frames) / 30.0
    lower, upper = body.limits[:, 0], body.limits[:, 1]
    phase = np.random.default_rng(3).uniform(0, 2 * np.pi, body.dof)
    amplitude = 0.25 * (upper - lower) / 2
    q = np.clip(body.default_q + amplitude * (np.sin(2.5 * t[:, None] + phase) - np.sin(phase)), lower, upper)
    root = np.tile(np.eye(4), (frames, 1, 1))
    yaw = 0.4 * t
    root[:, :2, :2] = np.stack([np.stack([np.cos(yaw), -np.sin(yaw)], 1), np.stack([np.sin(yaw), np.cos(yaw)], 1)], 1)
    root[:, :3, 3] = np.stack([0.6 * t, -0.2 * t, 1.056 - 0.03 * np.sin(3 * t)], axis=1)
    return Clip(30.0, body.joint_names, q, root)


def test_clip_bvh_clip_round_trip(tmp_path, human):
    clip = _smooth_clip(human)
    path = write_bvh(clip, tmp_path / "round.bvh", human)
    assert read_bvh(path).names[0] == "middle_pelvis"
    back, report = import_bvh(path, body=human)
    assert report.joint_map == "redsdf" and report.clamped == {}
    assert back.joint_names == clip.joint_names and back.frames == clip.frames
    assert_close(back.q, clip.q, 1e-4, "joint values, radians")
    assert_close(back.root, clip.root, 1e-5, "root poses")


def test_clamp_counts_and_names_the_joint(tmp_path, human, caplog):
    frames = poses()
    for frame in frames[2:5]:  # the left knee bent 25 degrees the wrong way in three frames
        frame["LeftLeg"] = (0.0, -25.0, 0.0)
    path = write_skeleton_bvh(tmp_path / "knee.bvh", CMU, frames)
    with caplog.at_level(logging.WARNING, logger="redsdf.motion.retarget"):
        clip, report = import_bvh(path, body=human)
    count, past = report.clamped["left_knee_Z"]
    assert count == 3 and abs(past - np.radians(25)) < np.radians(3), report.clamped
    assert "left_knee_Z in 3 of 5 frames" in caplog.text
    knee = clip.q[:, human.joint_names.index("left_knee_Z")]
    assert np.all(knee >= human.limits[human.joint_names.index("left_knee_Z"), 0])


def test_bad_files_give_a_one_line_error(tmp_path, human):
    good = write_skeleton_bvh(tmp_path / "good.bvh", CMU, poses()).read_text()
    cases = {"empty.bvh": "", "text.bvh": "hello world\n", "truncated.bvh": good[: good.index("MOTION") + 40],
             "short.bvh": good.replace("Frames: 5", "Frames: 50")}
    for name, text in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(InputError) as caught:
            import_bvh(tmp_path / name, body=human)
        assert "\n" not in str(caught.value) and name in str(caught.value)
    (tmp_path / "names.bvh").write_text(good.replace("Hips", "pelvis").replace("Spine", "torso"))
    with pytest.raises(InputError, match="no built-in joint map .* its joints are pelvis, LHipJoint"):
        import_bvh(tmp_path / "names.bvh", body=human)
    assert main(["clips", "--bvh", str(tmp_path / "names.bvh"), "--out", str(tmp_path / "out")]) == 2


def test_joint_map_file_for_other_names(tmp_path, human):
    renamed = {"Hips": "pelvis", "Spine": "torso", "Spine1": "chest", "Neck": "neck", "Head": "head"}
    text = write_skeleton_bvh(tmp_path / "x.bvh", CMU, poses()).read_text()
    for old, new in renamed.items():
        text = text.replace(f"JOINT {old}\n", f"JOINT {new}\n").replace(f"ROOT {old}\n", f"ROOT {new}\n")
    (tmp_path / "other.bvh").write_text(text)
    roles = {"Hips": "pelvis", "Spine": "torso", "Chest": "chest", "Neck": "neck", "Head": "head"}
    roles.update({f"{s}{p}": f"{s}{p}" for s in ("Left", "Right") for p in ("Arm", "ForeArm", "Hand", "UpLeg", "Leg",
                                                                         "Foot", "Shoulder")})
    (tmp_path / "map.json").write_text(json.dumps(roles))
    out = tmp_path / "clips"
    assert main(["clips", "--bvh", str(tmp_path / "other.bvh"), "--out", str(out), "--joint-map",
                 str(tmp_path / "map.json")]) == 0
    record = json.loads((out / "bvh-import.json").read_text())["clips"]["other.npz"]
    assert record["joint_map"] == roles and record["config"]["place"] == "recorded"
    (tmp_path / "bad.json").write_text(json.dumps({**roles, "Tail": "tail"}))
    assert main(["clips", "--bvh", str(tmp_path / "other.bvh"), "--out", str(out), "--joint-map",
                 str(tmp_path / "bad.json")]) == 2


def test_places(tmp_path, human):
    path = write_skeleton_bvh(tmp_path / "walk.bvh", MIXAMO, poses("mixamorig:"))
    recorded, _ = import_bvh(path, RetargetConfig(place="recorded"), body=human)
    in_place, _ = import_bvh(path, RetargetConfig(place="in-place"), body=human)
    table, _ = import_bvh(path, RetargetConfig(place="table"), body=human)
    assert_close(in_place.root[:, :2, 3], np.zeros((5, 2)), 1e-6, "in place: no horizontal drift")
    assert_close(in_place.root[:, 2, 3], recorded.root[:, 2, 3], 1e-6, "in place: the height as recorded")
    scene = RetargetConfig().scene
    stance = [scene.table_centre[0] + scene.table_half_extents[0] + np.mean(scene.stand_gap), scene.table_centre[1]]
    assert_close(table.root[:, :2, 3], np.tile(stance, (5, 1)), 1e-6, "across the table")
    facing = table.root[0, :2, 0]
    assert_close(facing / np.linalg.norm(facing), [-1.0, 0.0], 1e-6, "facing the robot at the first frame")
    assert_close(table.q, recorded.q, 1e-6, "the same joints")
    with pytest.raises(InputError, match="past-table needs a clip that travels"):
        import_bvh(path, RetargetConfig(place="past-table"), body=human)


def test_clips_command_end_to_end(tmp_path):
    frames = [poses("mixamorig:")[min(k // 8, 4)] | {"position": (0.5 * k, 95.0, 1.0 * k)} for k in range(31)]
    (tmp_path / "bvh").mkdir()
    write_skeleton_bvh(tmp_path / "bvh" / "tiny.bvh", MIXAMO, frames, fps=60.0)
    out = tmp_path / "clips"
    assert main(["clips", "--bvh", str(tmp_path / "bvh"), "--out", str(out), "--fps", "30"]) == 0
    clip = read_clip(out / "tiny.npz")
    assert clip.fps == 30.0 and clip.frames == resampled_frames(31, 60.0, 30.0) == 16
    assert clip.body == "human" and len(clip.joint_names) == 36 and clip.height_m is None
    small = tmp_path / "small"
    assert main(["clips", "--bvh", str(tmp_path / "bvh"), "--out", str(small), "--fps", "30", "--height", "1.6"]) == 0
    shorter = read_clip(small / "tiny.npz")
    assert shorter.height_m == pytest.approx(1.6, abs=1e-6)
    assert np.allclose(shorter.q, clip.q, atol=1e-5), "the same angles"
    travel = np.linalg.norm(np.diff(clip.root[:, :2, 3], axis=0), axis=1).sum()
    assert np.linalg.norm(np.diff(shorter.root[:, :2, 3], axis=0), axis=1).sum() == pytest.approx(
        travel * 1.6 / 1.787, rel=0.01), "the root's path scaled by the height ratio"
