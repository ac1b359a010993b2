"""The stacked pass of the per-link model: it equals each network's own fused query and the group-by-group
reference (values, x-gradients, q-gradients), its pruning never changes the minimum, and clusters of whole pieces
compose to the union."""

import numpy as np
import pytest
import torch
import trimesh

import redsdf
from conftest import assert_close
from redsdf.geometry.articulated import load_articulated
from redsdf.geometry.bodies import Body, piece_boxes, split_by_place
from redsdf.model.fast import FastQuery
from redsdf.model.links import CompositionConfig, LinkField, LinkGroup, from_networks
from redsdf.model.redsdf import ReDSDFConfig, ReDSDFNet
from redsdf.model.stacked import StackedNetworks
from redsdf.data.surface import surface_anchors

NO_BLEND = CompositionConfig(blend_radii=1e6)


def _random_net(width: int, seed: int, centre=(0.0, 0.0, 0.0), radius: float = 0.2) -> ReDSDFNet:
    """A static ReDSDF with weights large enough that many ReLUs switch, so that a wrong mask shows."""
    torch.manual_seed(seed)
    net = ReDSDFNet(ReDSDFConfig(hidden=width, layers=4), dof=0)
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0, 0.3)
    net.set_frame(np.asarray(centre), radius)
    return net.eval()


def test_stacked_pass_equals_each_networks_fused_query():
    nets = [_random_net(w, k, centre=(0.1 * k, 0, 0)) for k, w in enumerate((32, 16, 32, 24))]
    stacked = StackedNetworks(nets)
    rng = np.random.default_rng(0)
    x = torch.tensor(rng.normal(0, 0.4, (300, 3)), dtype=torch.float32)
    for owners in (rng.integers(0, 4, 300), rng.integers(1, 3, 300), np.full(300, 2)):  # all, some, one network
        owners = torch.as_tensor(np.sort(owners))
        d, g = stacked(x, owners)
        value, none = stacked(x, owners, gradient=False)
        assert none is None
        for k, net in enumerate(nets):
            mine = owners == k
            if not mine.any():
                continue
            d_ref, g_ref = FastQuery(net)(x[mine].contiguous())
            assert_close(d[mine], d_ref, 2e-6, f"network {k}: distance")
            assert_close(value[mine], d_ref, 2e-6, f"network {k}: distance without the gradient")
            assert_close(g[mine], g_ref, 5e-6, f"network {k}: gradient")
    assert stacked.flops_per_pair() > stacked.flops_per_pair(gradient=False) > 2 * 3 * 32 * 32


def test_gathered_weights_are_kept_for_recent_sets_and_bounded():
    nets = [_random_net(16, k) for k in range(5)]
    stacked = StackedNetworks(nets)
    x = torch.tensor(np.random.default_rng(1).normal(0, 0.3, (40, 3)), dtype=torch.float32)
    sets = [(1, 2), (0, 3), (2, 4), (0, 1, 4), (1, 2)]
    answers = []
    for owners in sets:
        nets_of = torch.as_tensor(np.sort(np.resize(owners, 40)))
        answers.append(stacked(x, nets_of))
        assert sum(map(len, stacked._gathered)) <= 2 * len(nets), "at most twice the weights, gathered"
    for a, b in zip(answers[0], answers[-1]):
        assert torch.equal(a, b), "the same set of networks asked again: the same answer"
    assert list(stacked._gathered)[-1] == (1, 2), "the set asked last is the newest"


def test_stacked_networks_refuse_what_cannot_stack():
    with pytest.raises(ValueError, match="static"):
        StackedNetworks([ReDSDFNet(ReDSDFConfig(hidden=8), dof=2)])
    with pytest.raises(ValueError, match="layers"):
        StackedNetworks([ReDSDFNet(ReDSDFConfig(hidden=8, layers=3)), ReDSDFNet(ReDSDFConfig(hidden=8, layers=4))])


@pytest.fixture(scope="module")
def tiago_links():
    """The shipped TIAGo++ per-link model, stacked and group by group."""
    model = redsdf.load("tiago-self-links")
    reference = LinkField(model.chain, model.groups, model._base, model.centre, model.radius, model.body_name,
                          model.config, model.metadata, batched=False)
    return model, reference


def _near_arm(body, q, count, seed):
    """Points 2 to 20 cm from the posed body, as a controller's points of interest beside it (trimesh's sampling:
    these tests need no ray casting)."""
    rng = np.random.default_rng(seed)
    mesh = body.posed(q).as_mesh()
    points, faces = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return (points + mesh.face_normals[faces] * rng.uniform(0.02, 0.2, (len(points), 1))).astype(np.float32)


def _configurations(body, count, seed):
    """(count, dof) uniform within the joint limits (self-collision does not matter to these comparisons)."""
    return np.random.default_rng(seed).uniform(body.limits[:, 0], body.limits[:, 1], (count, body.dof))


def test_batched_pass_equals_the_group_by_group_reference(tiago_links):
    model, reference = tiago_links
    body = load_articulated("tiago-self")
    rng = np.random.default_rng(1)
    configurations = _configurations(body, 3, seed=5)
    for k, q in enumerate(configurations):
        random_points = rng.uniform(-1, 1, (400, 3)).astype(np.float32) * [0.7, 0.7, 0.8] + [0, 0, 0.8]
        for x in (random_points, _near_arm(body, q, 132, seed=k)):
            for cutoff in (None, 0.05, 0.12):
                d, g = model.distance(x, q, cutoff=cutoff)
                d_ref, g_ref = reference.distance(x, q, cutoff=cutoff)
                assert_close(d, d_ref, 2e-6, f"configuration {k}, cutoff {cutoff}: distance")
                assert_close(g, g_ref, 2e-5, f"configuration {k}, cutoff {cutoff}: x-gradient")
            _, _, gq = model.distance_with_q_gradient(x, q)
            _, _, gq_ref = reference.distance_with_q_gradient(x, q)
            assert_close(gq, gq_ref, 2e-5, f"configuration {k}: q-gradient")


def test_pruning_never_changes_the_minimum(tiago_links):
    """Against every group asked at every point: the minimum of the groups' own answers, each no nearer than its
    bounding sphere (the composition's floor outside a group's bounds)."""
    model, _ = tiago_links
    body = load_articulated("tiago-self")
    q = _configurations(body, 1, seed=7)[0]
    rng = np.random.default_rng(2)
    x = np.concatenate([_near_arm(body, q, 300, seed=3),
                        rng.uniform(-1, 1, (300, 3)) * [0.8, 0.8, 1.0] + [0, 0, 0.8]]).astype(np.float32)
    unpruned = LinkField(model.chain, [LinkGroup(g.name, g.centre, g.radius, g.query, net=g.net) for g in model.groups],
                         model._base, model.centre, model.radius, model.body_name, NO_BLEND)
    poses = model._pose_chain.forward(torch.tensor(q[None], dtype=torch.float32))[0, model._frames]
    root = torch.from_numpy(x)  # the chain's root is the base frame for TIAGo++
    answers = []
    for g, p in zip(model.groups, poses):
        local = ((root - p[:3, 3]) @ p[:3, :3]).contiguous()
        floor = (local - torch.as_tensor(g.centre, dtype=torch.float32)).norm(dim=1) - g.radius
        d = g.query(local)[0]
        answers.append(torch.where(floor > 0, torch.maximum(d, floor), d))  # no nearer than its bounding sphere
    d, _ = unpruned.distance(x, q)
    assert_close(d, torch.stack(answers).min(dim=0).values.numpy(), 2e-6, "pruned minimum against the full one")


def _spheres(centres, radii) -> Body:
    return Body("spheres", tuple(trimesh.creation.icosphere(subdivisions=3, radius=r).apply_translation(c)
                                 for c, r in zip(centres, radii)))


def test_clusters_of_whole_pieces_compose_to_the_union():
    centres = np.array([[0.0, 0, 0], [0.5, 0, 0], [0.55, 0.3, 0], [-0.4, 0.1, 0.2], [0.1, -0.4, 0.0]])
    radii = np.array([0.1, 0.08, 0.12, 0.05, 0.09])
    body = _spheres(centres, radii)
    clusters = split_by_place(body, max_area=0.15)
    assert len(clusters) > 2
    members = sorted(tuple(np.round(p.centroid, 6)) for c in clusters for p in c.parts)
    assert members == sorted(tuple(np.round(p.centroid, 6)) for p in body.parts), "every piece once"
    assert all(sum(p.area for p in c.parts) <= 0.15 or len(c.parts) == 1 for c in clusters)

    def sphere_query(indices):  # a cluster's field: its spheres' analytic distance
        c, r = torch.tensor(centres[indices], dtype=torch.float32), torch.tensor(radii[indices], dtype=torch.float32)

        def query(x):
            offset = x[:, None] - c[None]
            gaps = offset.norm(dim=2) - r[None]
            d, k = gaps.min(dim=1)
            return d, offset[torch.arange(len(x)), k] / (d + r[k]).unsqueeze(1)
        return query

    chain = load_articulated("tiago-self").chain  # every cluster on its root link: q moves none of them
    groups = []
    for cluster in clusters:
        indices = [int(np.argmin(np.linalg.norm(centres - p.centroid, axis=1))) for p in cluster.parts]
        groups.append(LinkGroup("base_footprint", cluster.centre, cluster.radius, sphere_query(indices),
                                surface=torch.from_numpy(surface_anchors(cluster)),
                                boxes=torch.from_numpy(piece_boxes(cluster))))
    field = LinkField(chain, groups, np.eye(4), body.centre, body.radius, config=NO_BLEND)
    x = np.random.default_rng(0).uniform(-0.8, 0.9, (2000, 3)).astype(np.float32)
    d, g = field.distance(x, np.zeros(chain.dof))
    offsets = x[:, None] - centres[None]
    truth = (np.linalg.norm(offsets, axis=2) - radii).min(axis=1)
    assert_close(d, truth, 2e-6, "the minimum over clusters is the union's distance")
    assert_close(np.linalg.norm(g, axis=1), np.ones(len(x)), 1e-5, "unit gradients")
