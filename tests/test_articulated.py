"""Articulated bodies: kinematics against pybullet, Jacobians against finite differences, exact distance,
self-collision, sampling, mirroring, and the errors a user can cause."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import torch

from conftest import assert_close
from redsdf.errors import InputError, MeshError
from redsdf.geometry.articulated import ArticulatedBody, load_articulated, sample_configurations
from redsdf.geometry.exact import ExactDistance
from redsdf.geometry.urdf import BodySpec, resolve_urdf


@pytest.fixture(scope="module")
def tiago():
    return load_articulated("tiago")


@pytest.fixture(scope="module")
def tiago_self():
    return load_articulated("tiago-self")


def _pybullet_urdf_without_fingers(tmp_path) -> str:
    """tiago_dual.urdf without the finger links (pybullet holds at most 128 links), meshes resolved."""
    from redsdf.geometry.bodies import example_robot_data_root

    source = resolve_urdf("tiago_description/robots/tiago_dual.urdf")
    tree = ET.parse(source)
    root = tree.getroot()
    drop = {j.find("child").get("link") for j in root.findall("joint")
            if j.find("parent").get("link").startswith("hand_") and j.find("child").get("link").startswith("hand_")}
    for element in list(root):
        if element.tag == "link" and element.get("name") in drop:
            root.remove(element)
        elif element.tag == "joint" and element.find("child").get("link") in drop:
            root.remove(element)
    for mesh in root.iter("mesh"):
        mesh.set("filename", mesh.get("filename").replace("package://example-robot-data",
                                                          str(example_robot_data_root())))
    path = tmp_path / "tiago_no_fingers.urdf"
    tree.write(path)
    return str(path)


def test_forward_kinematics_matches_pybullet(tiago, tmp_path):
    import pybullet

    client = pybullet.connect(pybullet.DIRECT)
    try:
        robot = pybullet.loadURDF(_pybullet_urdf_without_fingers(tmp_path), useFixedBase=True, physicsClientId=client)
        joint_index, link_index = {}, {}
        for k in range(pybullet.getNumJoints(robot, physicsClientId=client)):
            info = pybullet.getJointInfo(robot, k, physicsClientId=client)
            joint_index[info[1].decode()], link_index[info[12].decode()] = k, k
        rng = np.random.default_rng(3)
        for q in rng.uniform(tiago.chain.lower, tiago.chain.upper, size=(5, tiago.dof)):
            for name, value in zip(tiago.joint_names, q):
                pybullet.resetJointState(robot, joint_index[name], value, physicsClientId=client)
            poses = tiago.link_poses(q)[0]
            compared = 0
            for name, pose in zip(tiago.link_names, poses):
                state = pybullet.getLinkState(robot, link_index[name], computeForwardKinematics=True,
                                              physicsClientId=client)
                assert_close(pose[:3, 3], state[4], 1e-5, f"position of {name}")
                rotation = np.array(pybullet.getMatrixFromQuaternion(state[5])).reshape(3, 3)
                assert_close(pose[:3, :3], rotation, 1e-5, f"orientation of {name}")
                compared += 1
            assert compared == len(tiago.link_names)  # the root, base_footprint, has no geometry
    finally:
        pybullet.disconnect(client)


def test_point_jacobian_matches_finite_differences(tiago):
    chain = tiago.chain
    rng = np.random.default_rng(0)
    q = torch.from_numpy(rng.uniform(chain.lower, chain.upper)[None])
    links = np.array([chain.link_index[n] for n in ("arm_left_tool_link", "hand_right_palm_link", "head_2_link")])
    points = torch.from_numpy(rng.normal(scale=0.05, size=(3, 3)))
    positions, jacobian = chain.point_jacobian(q, links, points)
    step = 1e-6
    for column in range(chain.dof):
        shifted = q.clone()
        shifted[0, column] += step
        moved, _ = chain.point_jacobian(shifted, links, points)
        assert_close(jacobian[:, :, column], (moved - positions) / step, 1e-5, f"column {chain.joint_names[column]}")


def test_presets_reduce_the_hands_and_pick_the_papers_joints(tiago, tiago_self):
    assert tiago.dof == 17 and len(tiago.link_names) < 128
    assert tiago.hulls == {"hand_left_palm_link": 36, "hand_right_palm_link": 36}
    assert tiago_self.joint_names == ("torso_lift_joint",) + tuple(f"arm_left_{k}_joint" for k in range(1, 8))
    assert not any("right" in n and ("arm" in n or "hand" in n) for n in tiago_self.link_names)


def test_articulated_distance_matches_the_posed_mesh(tiago):
    q = np.random.default_rng(1).uniform(tiago.chain.lower, tiago.chain.upper)
    rng = np.random.default_rng(2)
    x = tiago.centre + rng.uniform(-1, 1, size=(3000, 3))
    d, g = tiago.exact(x, q)
    d_posed, g_posed = ExactDistance(tiago.posed(q))(x)
    assert_close(d, d_posed, 1e-6, "distance")
    outside = np.abs(d) > 1e-3
    assert_close(g[outside], g_posed[outside], 2e-3, "gradient (Open3D computes in float32)")


def test_two_link_distances_and_collision(two_link_urdf):
    body = ArticulatedBody(BodySpec(str(two_link_urdf)))
    assert body.joint_names == ("shoulder", "elbow") and body.link_names == ("base", "upper", "fore")
    d, _ = body.exact(np.array([[0.25, 0, 0.8]]), [0, 0])
    assert_close(d, [0.2], 1e-6, "above the upper link")
    d, _ = body.exact(np.array([[0, 0.25, 0.8]]), [np.pi / 2, 0])
    assert_close(d, [0.2], 1e-6, "above the turned upper link")
    assert not body.in_collision([0, 0])
    assert body.collisions([0, 3.1]) == [("base", "fore")]
    # The upper link rests on the base column: adjacent links are never reported.
    assert ("base", "upper") not in body.collisions([0, 3.1])


def test_sampling_stays_within_limits_rejects_collisions_and_is_seeded(two_link_urdf):
    body = ArticulatedBody(BodySpec(str(two_link_urdf)))
    q, record = sample_configurations(body, 40, seed=5)
    assert q.shape == (40, 2)
    assert (q >= body.chain.lower).all() and (q <= body.chain.upper).all()
    assert not any(body.in_collision(c) for c in q)
    assert record["rejected"] > 0  # about one in ten draws bends the elbow into the base
    again, _ = sample_configurations(body, 40, seed=5)
    assert np.array_equal(q, again)


def test_mirrored_self_collision_model_matches_the_right_arm(tiago):
    """The paper's mirroring (III-B): distance to body + right arm at q equals distance to body + left arm at
    the same joint values, queried at the point mirrored through y = 0, up to the URDF's asymmetry: about 3 mm
    on the arm links (7 mm at worst, by the second link, since the open pieces of links 4 and 5 are closed by
    their convex hulls), and up to about 3 cm next to the torso lift and first arm link, whose meshes are not
    symmetric."""
    left = load_articulated("tiago-self")
    right = load_articulated("tiago", exclude=("arm_left_1_link",),
                             joints=("torso_lift_joint", "arm_right_?_joint"))
    rng = np.random.default_rng(4)
    q = rng.uniform(left.chain.lower, left.chain.upper)
    x = right.centre + rng.uniform(-0.8, 0.8, size=(4000, 3))
    d_right, _, nearest = right.exact.query(x, right.link_poses(q)[0], np.arange(len(right.links)))
    d_mirrored, _ = left.exact(x * [1, -1, 1], q)
    near = np.abs(d_right) < 0.3
    error = np.abs(d_mirrored - d_right)
    assert np.median(error[near]) < 1e-4
    on_arm = near & np.isin(nearest, [k for k, n in enumerate(right.link_names)
                                      if n.startswith(("arm_right_", "wrist_right", "hand_right")) and n != "arm_right_1_link"])
    assert on_arm.sum() > 100 and error[on_arm].max() < 8e-3 and np.quantile(error[on_arm], 0.9) < 3.5e-3
    assert error[near].max() < 0.035


def test_bad_input_errors(tmp_path, two_link_urdf, tiago):
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot name='x'><link name='a'>")
    with pytest.raises(MeshError, match="cannot parse URDF"):
        ArticulatedBody(BodySpec(str(broken)))
    missing = tmp_path / "missing_mesh.urdf"
    missing.write_text(two_link_urdf.read_text().replace('<box size="0.2 0.2 0.5"/>',
                                                         '<mesh filename="nowhere.stl"/>'))
    with pytest.raises(MeshError, match="names mesh nowhere.stl"):
        ArticulatedBody(BodySpec(str(missing)))
    with pytest.raises(InputError, match="no link matches 'arm_middle_1_link'"):
        load_articulated("tiago", exclude=("arm_middle_1_link",))
    q = tiago.default_q.copy()
    q[0] = 0.5
    with pytest.raises(InputError, match="torso_lift_joint"):
        tiago.link_poses(q)
    with pytest.raises(MeshError, match="no URDF named 'no_such_robot'"):
        load_articulated("no_such_robot")


def _raycasting_scene(meshes):
    """An Open3D ray-casting scene of the triangles of ``meshes`` (float32)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    for mesh in meshes:
        scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                            o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    return scene


def test_mirrored_field_reflects_points_and_gradients(tiago_self):
    """MirroredField on the exact field of body + left arm is the exact field of its mirror image, measured on the
    posed meshes reflected through y = 0 here (y negated, faces reversed), with Open3D alone: outside every part
    the distance to the nearest triangle, inside minus the deepest penetration into a part holding the point (the
    body's parts overlap: its distance is the minimum over parts; a closed part's inside by ray parity)."""
    import open3d as o3d
    import trimesh

    from redsdf.model.field import ExactField, MirroredField

    rng = np.random.default_rng(6)
    q = rng.uniform(tiago_self.chain.lower, tiago_self.chain.upper)
    x = tiago_self.centre * [1, -1, 1] + rng.uniform(-0.6, 0.6, size=(500, 3))  # around the mirror image
    x = x.astype(np.float32).astype(np.float64)  # the field answers in float32
    image = [trimesh.Trimesh(part.vertices * [1, -1, 1], part.faces[:, ::-1], process=False)
             for part in tiago_self.posed(q).parts]
    query = o3d.core.Tensor(x.astype(np.float32))
    scene = _raycasting_scene(image)
    expected = scene.compute_distance(query).numpy().astype(np.float64)
    nearest = scene.compute_closest_points(query)["points"].numpy().astype(np.float64)
    depth = np.zeros(len(x))
    for part in image:
        lower, upper = part.bounds
        rows = np.flatnonzero(np.all((x >= lower) & (x <= upper), axis=1))
        if len(rows):
            signed = _raycasting_scene([part]).compute_signed_distance(query[rows]).numpy()
            depth[rows] = np.maximum(depth[rows], -signed)
    inside = depth > 0
    expected[inside] = -depth[inside]
    assert inside.sum() >= 5 and (np.abs(expected) < 0.05).sum() >= 50, "points inside and near the surface"
    d, g = MirroredField(ExactField(tiago_self)).distance(x, q)
    assert_close(d, expected, 1e-5, "distance to the mirror image (float32)")
    clear = ~inside & (expected > 1e-3)  # outside, away from the surface: the gradient points from the nearest point
    away = (x - nearest)[clear] / expected[clear, None]
    assert_close(g[clear], away, 2e-3, "gradient (Open3D computes in float32)")


def test_range_fraction_narrows_the_configuration_space_around_the_reference(two_link_urdf):
    body = ArticulatedBody(BodySpec(str(two_link_urdf), range_fraction=0.5))
    assert_close(body.limits, [[-1.5, 1.5], [-1.55, 1.55]], 1e-12, "limits")
    q, _ = sample_configurations(body, 20, seed=0)
    assert (np.abs(q) <= [1.5, 1.55]).all()
    with pytest.raises(InputError, match="elbow"):
        body.check_q([0, 2.0])
