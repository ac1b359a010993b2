"""The sphere baseline: analytic distances, signs and unit normals, and the paper's 30 spheres on TIAGo++."""

import numpy as np
import pytest
import torch

from conftest import assert_close
from redsdf.geometry.articulated import load_articulated
from redsdf.model.spheres import sphere_distance, tiago_spheres
from redsdf.data.surface import sample_posed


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


def test_thirty_spheres_cover_tiago_and_follow_the_arms(tiago):
    spheres = tiago_spheres(tiago)
    assert len(spheres.links) == 30
    rng = np.random.default_rng(0)
    q = rng.uniform(tiago.chain.lower, tiago.chain.upper)
    points, _ = sample_posed(tiago, q, 4000, seed=1)
    d, _ = spheres.distance(points, q)
    assert np.quantile(d, 0.95) < 0.02  # nearly every surface point lies in a sphere, in any configuration
    # A sphere on the right palm moves with it.
    palm = tiago.link_names.index("hand_right_palm_link")
    k = int(np.flatnonzero(spheres.links == spheres.chain.link_index["hand_right_palm_link"])[0])
    pose = tiago.link_poses(q)[0, palm]
    expected = pose[:3, :3] @ spheres.centres[k].numpy() + pose[:3, 3]
    assert_close(spheres.world_centres(q)[k], expected, 1e-5, "palm sphere centre")
