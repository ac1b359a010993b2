"""The per-link kind of model: composition, pruning and blend against the exact distance, the q-gradient against
finite differences, the smooth minimum, checkpoints, and ``fit urdf --kind links`` end to end."""

import json

import numpy as np
import pytest
import torch

import redsdf
from conftest import assert_close
from redsdf.geometry.articulated import ArticulatedBody, sample_configurations
from redsdf.geometry.urdf import BodySpec
from redsdf.model.field import MirroredField
from redsdf.model.links import CompositionConfig, LinkField, from_networks
from redsdf.model.redsdf import ReDSDFConfig, ReDSDFNet
from test_cli import assert_one_line_error, run

NO_BLEND = CompositionConfig(blend_radii=1e6)


@pytest.fixture
def two_link(two_link_urdf) -> ArticulatedBody:
    return ArticulatedBody(BodySpec(str(two_link_urdf)))


def _points_around(body, q, count=600, spread=0.15, seed=0) -> np.ndarray:
    from redsdf.data.surface import sample_posed

    rng = np.random.default_rng(seed)
    points, _ = sample_posed(body, q, count, seed=seed)
    return (points + rng.normal(0, spread, points.shape)).astype(np.float32).astype(np.float64)


def test_groups_follow_the_joints_of_q(two_link):
    from redsdf.geometry.articulated import load_articulated

    assert [g.frame for g in two_link.rigid_groups()] == ["base", "upper", "fore"]
    groups = {g.frame: g.links for g in load_articulated("tiago-self").rigid_groups()}
    # The torso lift and the 7 left-arm joints move groups; the wheels, head and the hand's hull do not.
    assert list(groups) == ["base_footprint", "torso_lift_link"] + [f"arm_left_{k}_link" for k in range(1, 8)]
    assert "wheel_left_link" in groups["base_footprint"] and "head_2_link" in groups["torso_lift_link"]
    assert "hand_left_palm_link" in groups["arm_left_7_link"]


def test_composed_exact_distances_are_the_exact_distance(two_link):
    field = LinkField.from_body(two_link, config=NO_BLEND)
    for q in sample_configurations(two_link, 3, seed=1)[0]:
        x = _points_around(two_link, q)
        d, g = field.distance(x, q)
        d_exact, g_exact = two_link.exact(x, q)
        assert_close(d, d_exact, 2e-6, "distance: the minimum over groups, with pruning")
        away = np.abs(d_exact) > 1e-3
        assert_close(g[away], g_exact[away], 1e-3, "gradient turned back into the base frame")


def test_each_groups_own_distance_is_its_parts_and_their_minimum_the_field(two_link):
    """``parts``: each group's exact distance within the cutoff (inf beyond it, never for a group that could be
    nearer), whatever group is nearest; the minimum over them is the field's distance."""
    field = LinkField.from_body(two_link, config=NO_BLEND)
    assert field.part_names == ("base", "upper", "fore")
    q = sample_configurations(two_link, 1, seed=2)[0][0]
    x = _points_around(two_link, q)
    d, g = field.parts(x, q, cutoff=0.2)
    assert d.shape == (3, len(x)) and g.shape == (3, len(x), 3)
    poses = two_link.link_poses(q)[0]
    for k, name in enumerate(field.part_names):
        group = [r for r in two_link.rigid_groups() if r.frame == name][0]
        mesh_pose = poses[two_link.link_names.index(name)]
        local = (x - mesh_pose[:3, 3]) @ mesh_pose[:3, :3]
        from redsdf.geometry.exact import ExactDistance

        d_exact, g_exact = ExactDistance(group.body)(local)
        near = d_exact < 0.2
        assert_close(d[k][near], d_exact[near], 2e-6, f"{name}: its own distance within the cutoff")
        assert np.all((d[k] > 0.2 - 1e-6) | near), f"{name}: left out only beyond the cutoff"
        away = near & (np.abs(d_exact) > 1e-3)
        assert_close(g[k][away], g_exact[away] @ mesh_pose[:3, :3].T, 1e-3, f"{name}: gradient in the base frame")
    whole, _ = field.distance(x, q)
    within = d.min(axis=0) < 0.2
    assert_close(d.min(axis=0)[within], whole[within], 2e-6, "the minimum over the parts")


def test_a_cutoff_answers_far_points_by_a_bound_beyond_it(two_link):
    """Within the cutoff the answer is the composition's; beyond, a value still past the cutoff, with a unit
    gradient; per point and one q agree."""
    field = LinkField.from_body(two_link, config=NO_BLEND)
    q = sample_configurations(two_link, 1, seed=2)[0][0]
    x = _points_around(two_link, q, spread=0.4)
    d, g = field.distance(x, q)
    cutoff = 0.1
    d_cut, g_cut = field.distance(x, q, cutoff=cutoff)
    near = d < cutoff - 1e-6
    assert near.any() and (~near).any()
    assert_close(d_cut[near], d[near], 2e-6, "within the cutoff")
    assert (d_cut[~near] >= cutoff - 1e-6).all()
    assert (d_cut[~near] <= d[~near] + 1e-6).all(), "far points are answered by a bound from below"
    assert_close(np.linalg.norm(g_cut, axis=1), np.ones(len(x)), 1e-4, "unit gradients")
    rows, _ = field.distance(x, np.tile(q, (len(x), 1)), cutoff=cutoff)
    assert_close(rows, d_cut, 1e-6, "per-point q")
    mirrored, _ = MirroredField(field).distance(x * [1, -1, 1], q, cutoff=cutoff)
    assert_close(mirrored, d_cut, 1e-6, "through the mirror")


def test_per_point_configurations_match_one_at_a_time(two_link):
    field = LinkField.from_body(two_link, config=NO_BLEND)
    q = sample_configurations(two_link, 2, seed=4)[0]
    first, second = _points_around(two_link, q[0], 50), _points_around(two_link, q[1], 50, seed=1)
    rows = np.concatenate([np.tile(q[0], (len(first), 1)), np.tile(q[1], (len(second), 1))])
    d, g = field.distance(np.concatenate([first, second]), rows)
    d0, g0 = field.distance(first, q[0])
    d1, g1 = field.distance(second, q[1])
    assert_close(d, np.concatenate([d0, d1]), 1e-6, "distance")
    assert_close(g, np.concatenate([g0, g1]), 1e-5, "gradient")


def test_far_away_the_body_blends_into_the_centre_distance(two_link):
    field = LinkField.from_body(two_link)
    q = two_link.default_q
    rng = np.random.default_rng(3)
    direction = rng.normal(size=(200, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    near = _points_around(two_link, q, 200)
    far = two_link.centre + direction * 30 * two_link.radius
    d, g = field.distance(np.concatenate([near, far]), q)
    n = len(near)
    assert_close(d[:n], two_link.exact(near, q)[0], 1e-5, "the blend is off near the body")
    assert_close(d[n:], np.linalg.norm(far - two_link.centre, axis=1), 1e-3, "distance at 30 radii")
    assert_close(g[n:], direction, 1e-5, "gradient at 30 radii")
    # Between, d is the eq. 2 mix of the two, and its gradient the derivative of that mix.
    mid = two_link.centre + direction[:20] * 10 * two_link.radius
    eps = 1e-3
    d_mid, g_mid = field.distance(mid, q)
    numeric = np.stack([(field.distance(mid + eps * e, q)[0] - field.distance(mid - eps * e, q)[0]) / (2 * eps)
                        for e in np.eye(3)], axis=1)
    assert_close(g_mid, numeric, 2e-3, "gradient through the blend")


def test_q_gradient_matches_finite_differences(two_link):
    field = LinkField.from_body(two_link, config=NO_BLEND)
    q = np.array([0.4, -0.9])
    x = _points_around(two_link, q, 300, spread=0.05, seed=2)
    d, _, dq = field.distance_with_q_gradient(x, q)
    eps = 1e-4
    numeric = np.stack([(two_link.exact(x, q + eps * e)[0] - two_link.exact(x, q - eps * e)[0]) / (2 * eps)
                        for e in np.eye(2)], axis=1)
    error = np.abs(dq - numeric).max(axis=1)
    # Points where the nearest feature or link changes within eps have a kink: all others agree.
    assert np.quantile(error, 0.95) < 1e-3 and np.abs(numeric).max() > 0.1
    with pytest.raises(redsdf.errors.InputError, match="one configuration"):
        field.distance_with_q_gradient(x[:2], np.stack([q, q + 0.1]))


def test_smooth_minimum_converges_to_the_minimum(two_link):
    q = np.array([0.3, 1.2])
    x = _points_around(two_link, q, 400)
    hard, _ = LinkField.from_body(two_link, config=NO_BLEND).distance(x, q)
    gaps = []
    for k in (3e-2, 3e-3, 3e-4):
        smooth, _ = LinkField.from_body(two_link, config=CompositionConfig(smooth=k, blend_radii=1e6)).distance(x, q)
        assert np.all(smooth <= hard + 1e-6) and np.all(hard - smooth <= k * np.log(3) + 1e-6)
        gaps.append(np.abs(hard - smooth).max())
    assert gaps[0] > gaps[1] > gaps[2] and gaps[2] < 1e-3


def _random_link_field(body, hidden=16) -> LinkField:
    torch.manual_seed(0)
    groups = body.rigid_groups()
    nets = []
    for group in groups:
        net = ReDSDFNet(ReDSDFConfig(hidden=hidden, layers=3), dof=0)
        net.set_frame(group.body.centre, group.body.radius)
        nets.append(net)
    return from_networks(body.chain, nets, [g.frame for g in groups], body.base, body.centre, body.radius,
                         body.name, metadata={"body": body.describe()})


def test_checkpoint_round_trip_and_mirror(two_link, tmp_path):
    field = _random_link_field(two_link)
    field.save(tmp_path / "model")
    loaded = redsdf.load(tmp_path / "model")
    assert isinstance(loaded, LinkField) and loaded.joint_names == ("shoulder", "elbow")
    x, q = _points_around(two_link, [0.2, 0.5], 100), np.array([0.2, 0.5])
    for a, b in zip(field.distance(x, q), loaded.distance(x, q)):
        assert_close(a, b, 1e-6, "after the round trip")
    mirrored_x = x * np.array([1, -1, 1])
    d_mirror, g_mirror = MirroredField(loaded).distance(mirrored_x, q)
    d, g = loaded.distance(x, q)
    assert_close(d_mirror, d, 1e-6, "mirror distance")
    assert_close(g_mirror, g * np.array([1, -1, 1]), 1e-6, "mirror gradient")
    meta = json.loads((tmp_path / "model" / "model.json").read_text())
    assert meta["kind"] == "links" and len(meta["architecture"]["groups"]) == 3
    with pytest.raises(redsdf.errors.InputError, match="outside the limits of joint 'elbow'"):
        loaded.distance(x, [0.0, 3.5])


def test_fit_urdf_kind_links_end_to_end(two_link_urdf, tmp_path, capsys):
    out = tmp_path / "links"
    code, printed, _ = run(capsys, "fit", "urdf", two_link_urdf, "--kind", "links", "--budget", "tiny", "--out", out,
                           "--quiet")
    assert code == 0 and "per-link model" in printed
    model = redsdf.load(out)
    assert isinstance(model, LinkField) and model.safety_margin > 0
    report = json.loads((out / "eval.json").read_text())
    assert report["configurations"]["count"] == 2 and report["near"]["points"] > 0
    assert sorted(p.name for p in (out / "groups").iterdir()) == ["base", "fore", "upper"]
    assert (out / "pictures" / "slice_z.png").stat().st_size > 0
    code, printed, _ = run(capsys, "eval", out, "--configs", "2", "--points", "600", "--json", tmp_path / "e.json")
    assert code == 0 and "Over 2 configurations" in printed
    # The timing itself is benchmarks/two_kinds.py's (which kind is faster depends on the body); here: the table
    # prints its JSON, on the points asked for.
    code, printed, _ = run(capsys, "bench", "--compare", out, "--repeats", "2", "--threads", "1", "--json",
                           tmp_path / "bench.json")
    assert code == 0
    result = json.loads((tmp_path / "bench.json").read_text())
    assert result["body"] == "two_link" and result["points"] == 132 and result["kinds"] == {str(out): "LinkField"}
    timings = result["timings"]
    assert list(timings) == [str(out), "exact distance"]
    exact = timings["exact distance"]["median_ms"]
    for name, kind in ((str(out), "LinkField"), ("exact distance", "ExactField")):
        row = timings[name]
        line = (f"| {name} | {kind} | {row['median_ms']:.3f} | {row['p99_ms']:.3f} | {row['cpu_median_ms']:.3f} "
                f"| {row['median_ms'] / exact:.2f} |")
        assert line in printed, f"the table does not print its JSON numbers: {line}"
    code, _, err = run(capsys, "fit", "table", "--kind", "links", "--out", tmp_path / "t")
    assert_one_line_error(code, err, "--kind links")


def test_voxel_grid_interpolates_the_exact_distance_and_bounds_it_outside(sphere_body):
    from redsdf.model.voxels import VoxelGrid

    grid = VoxelGrid(sphere_body, spacing=0.01, padding=0.1)
    rng = np.random.default_rng(0)
    inside = torch.tensor(rng.uniform(-0.38, 0.38, (2000, 3)), dtype=torch.float32)
    d, g = grid(inside)
    true = inside.norm(dim=1) - 0.3
    assert (d - true).abs().max() < 1e-3  # trilinear on a 1 cm grid of a 30 cm sphere (mesh error included)
    assert (g - inside / inside.norm(dim=1, keepdim=True)).norm(dim=1).median() < 0.01
    outside = torch.tensor(rng.uniform(0.5, 2.0, (500, 3)), dtype=torch.float32)
    d_out, _ = grid(outside)
    true_out = outside.norm(dim=1) - 0.3
    assert torch.all(d_out >= true_out - 1e-3)  # beyond the padding: an upper bound ...
    assert torch.all(d_out <= true_out * 1.6)  # ... of the right size


def test_voxel_link_field_composes_grids_through_the_kinematics(two_link):
    from redsdf.model.voxels import voxel_link_field

    field = voxel_link_field(two_link, spacing=0.01, padding=0.05, config=NO_BLEND)
    q = np.array([0.7, -1.1])
    x = _points_around(two_link, q, 400, spread=0.03)
    d, _ = field.distance(x, q)
    error = np.abs(d - two_link.exact(x, q)[0])
    assert np.median(error) < 1e-3 and error.max() < 6e-3  # box edges and corners are the worst for trilinear


def test_beyond_its_reach_a_group_answers_by_its_hull_vertices(two_link):
    from redsdf.fitting.links import hull_vertices

    groups = two_link.rigid_groups()
    plain = _random_link_field(two_link)
    anchors = [hull_vertices(g.body) for g in groups]
    reaches = [2.0 * g.body.radius for g in groups]
    nets = [g.net for g in plain.groups]
    field = from_networks(two_link.chain, nets, [g.frame for g in groups], two_link.base, two_link.centre,
                          two_link.radius, two_link.name, NO_BLEND, anchors=anchors, reaches=reaches)
    q = np.zeros(2)
    rng = np.random.default_rng(5)
    direction = rng.normal(size=(100, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    far = two_link.centre + direction * 6 * two_link.radius  # beyond every group's reach
    d, _ = field.distance(far, q)
    posed = [a @ p[:3, :3].T + p[:3, 3] for a, p in zip(anchors, two_link.link_poses(q)[0])]
    nearest = np.min([np.linalg.norm(far[:, None] - a[None], axis=2).min(axis=1) for a in posed], axis=0)
    assert_close(d, nearest, 1e-5, "the nearest hull vertex far away")
    assert np.all(d >= two_link.exact(far, q)[0] - 1e-6)  # an upper bound of the distance
    # Through the handover band (80 to 100 % of the base's reach) the gradient is the derivative of the mix.
    band = groups[0].body.centre + direction[:20] * 0.9 * reaches[0]
    eps = 1e-3
    _, g = field.distance(band, q)
    numeric = np.stack([(field.distance(band + eps * e, q)[0] - field.distance(band - eps * e, q)[0]) / (2 * eps)
                        for e in np.eye(3)], axis=1)
    assert np.median(np.abs(g - numeric)) < 2e-3
