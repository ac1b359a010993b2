"""The sphere baseline: analytic distances, signs and unit normals, a minimax fit on known balls, and the paper's 30
spheres on TIAGo++: covering their links, apart at the start, following the arms."""

import numpy as np
import pytest
import torch

from conftest import assert_close
from redsdf.geometry.articulated import load_articulated
from redsdf.model.spheres import (TIAGO_ARM_LINKS, TIAGO_BODY_LINKS, coverage, minimax_spheres, separate_at,
                                  sphere_distance, tiago_sphere_groups)


def test_sphere_distance_is_signed_with_unit_normals():
    centres = torch.tensor([[0.0, 0, 0], [2.0, 0, 0]])
    radii = torch.tensor([0.5, 0.25])
    x = torch.tensor([[0.0, 0, 1.0], [0.2, 0, 0], [2.0, 0.5, 0], [1.0, 0, 0]])
    d, n = sphere_distance(x, centres, radii)
    assert_close(d, [0.5, -0.3, 0.25, 0.5], 1e-6, "distance")
    assert_close(torch.linalg.vector_norm(n, dim=1), [1, 1, 1, 1], 1e-6, "unit normals")
    assert_close(n[1], [1, 0, 0], 1e-6, "normal inside points away from the centre")


@pytest.fixture(scope="module")
def tiago():
    return load_articulated("tiago")


def test_minimax_spheres_recover_two_balls():
    """Points on two unit spheres 5 m apart: two spheres hold them all, each the ball's own (radius 1)."""
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(4000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    points = directions + np.where(np.arange(4000)[:, None] < 2000, 0.0, [5.0, 0.0, 0.0])
    centres, radii = minimax_spheres(points, 2)
    order = np.argsort(centres[:, 0])
    assert_close(centres[order], [[0, 0, 0], [5, 0, 0]], 0.02, "centres")
    assert_close(radii, [1, 1], 0.02, "radii")
    inside = np.linalg.norm(points[:, None] - centres[None], axis=2) - radii[None] <= 1e-9
    assert inside.any(axis=1).all(), "every point held"


def _start(tiago) -> np.ndarray:
    from redsdf.envs.wbc import WholeBodyEnv

    env = WholeBodyEnv(body=tiago)
    try:
        return env.start_body_q
    finally:
        env.close()


def _group_links(name: str) -> tuple[str, ...]:
    return TIAGO_BODY_LINKS if name == "body" else tuple(n.format(side=name) for n in TIAGO_ARM_LINKS)


@pytest.fixture(scope="module")
def start(tiago):
    return _start(tiago)


@pytest.fixture(scope="module")
def fitted(tiago, start):
    return tiago_sphere_groups(tiago, start=start)


def test_thirty_fitted_spheres_cover_their_links_and_keep_apart_at_the_start(tiago, start, fitted):
    groups = fitted
    assert [len(g.radii) for g in groups.values()] == [18, 6, 6]
    q = np.random.default_rng(0).uniform(tiago.chain.lower, tiago.chain.upper)
    for name, group in groups.items():  # spheres are fixed to links: they cover in any configuration
        covered = coverage(group, tiago, _group_links(name), q)
        assert covered["inside"] > 0.99 and covered["outside_max_m"] < 0.01, (name, covered)
    for a, b in (("left", "body"), ("right", "body"), ("left", "right")):
        gap = (torch.cdist(groups[a].world_centres(start).double(), groups[b].world_centres(start).double())
               - groups[a].radii.double()[:, None] - groups[b].radii.double()[None])
        assert float(gap.min()) >= -1e-6, f"{a} and {b} overlap at the start"
    authors = tiago_sphere_groups(tiago, layout="authors", start=start)
    assert coverage(authors["left"], tiago, _group_links("left"), q)["inside"] < 0.7, "their arm radii are small"
    assert_close(sorted(authors["left"].radii.tolist()), sorted([0.06, 0.08, 0.07, 0.06, 0.06, 0.05]), 1e-6, "radii")


def test_overlapping_groups_are_shrunk_apart(tiago, start, fitted):
    from redsdf.model.spheres import SphereField

    groups = {name: SphereField(tiago, g.sphere_links, g.centres.numpy(), g.radii.numpy())
              for name, g in fitted.items()}
    groups["left"].radii += 0.3  # now they reach into the body
    shrunk = separate_at(groups, [("left", "body")], start)
    assert shrunk["left"] > 0 and shrunk["body"] > 0
    gap = (torch.cdist(groups["left"].world_centres(start).double(), groups["body"].world_centres(start).double())
           - groups["left"].radii.double()[:, None] - groups["body"].radii.double()[None])
    assert float(gap.min()) >= -1e-6


def test_thirty_spheres_follow_the_arms(tiago, fitted):
    from redsdf.model.spheres import SphereField

    spheres = SphereField(tiago, [n for g in fitted.values() for n in g.sphere_links],
                          np.concatenate([g.centres.numpy() for g in fitted.values()]),
                          np.concatenate([g.radii.numpy() for g in fitted.values()]))
    assert len(spheres.links) == 30
    q = np.random.default_rng(0).uniform(tiago.chain.lower, tiago.chain.upper)
    # A sphere on the right palm moves with it.
    palm = tiago.link_names.index("hand_right_palm_link")
    k = int(np.flatnonzero(spheres.links == spheres.chain.link_index["hand_right_palm_link"])[0])
    pose = tiago.link_poses(q)[0, palm]
    expected = pose[:3, :3] @ spheres.centres[k].numpy() + pose[:3, 3]
    assert_close(spheres.world_centres(q)[k], expected, 1e-5, "palm sphere centre")
    x = np.random.default_rng(1).uniform(-0.5, 0.5, (40, 3)) + [0.3, 0.0, 0.9]
    d, g = spheres.parts(x, q)  # one part per sphere: its own distance, its minimum the field's
    centres, radii = spheres.world_centres(q).numpy(), spheres.radii.numpy()
    assert spheres.part_names == tuple(spheres.sphere_links) and d.shape == (30, 40) and g.shape == (30, 40, 3)
    assert_close(d, np.linalg.norm(x[None] - centres[:, None], axis=2) - radii[:, None], 1e-5, "each sphere")
    assert_close(d.min(axis=0), spheres.distance(x, q)[0], 1e-6, "the minimum over the spheres")
