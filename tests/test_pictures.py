"""Pictures of a distance field, checked on a sphere whose field is known exactly."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from redsdf.evaluation import level_sets, pictures
from redsdf.errors import InputError, RedsdfError
from redsdf.geometry.bodies import Body
from redsdf.model.field import Field

CENTRE = np.array([0.1, -0.2, 0.3])
RADIUS = 0.25


class SphereField(Field):
    """Exact signed distance of a sphere: |x - c| - r, gradient (x - c) / |x - c|."""

    body_name = "sphere"
    joint_names = ()

    def __init__(self, centre: np.ndarray = CENTRE, radius: float = RADIUS):
        self.centre = torch.as_tensor(centre, dtype=torch.float32)
        self.radius = radius

    def _query(self, x: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        offset = x - self.centre
        norm = offset.norm(dim=1).clamp_min(1e-12)  # the centre itself: any unit gradient will do
        return norm - self.radius, offset / norm[:, None]


@pytest.fixture(scope="module")
def field() -> SphereField:
    return SphereField()


@pytest.fixture(scope="module")
def body() -> Body:
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=RADIUS)
    mesh.apply_translation(CENTRE)
    return Body(name="sphere", parts=(mesh,))


def _no_temporaries(folder) -> list[str]:
    return [p.name for p in folder.iterdir() if p.name.startswith(".") or p.name.endswith(".tmp")]


def test_evaluate_in_chunks_equals_one_call(field):
    points = np.random.default_rng(1).uniform(-1, 1, size=(1000, 3))
    d_one, g_one = field.distance(points)
    d_chunked, g_chunked = level_sets.evaluate(field, points, chunk=77)
    assert d_chunked.shape == (1000,) and g_chunked.shape == (1000, 3)
    assert np.array_equal(d_chunked, d_one), f"max diff {np.abs(d_chunked - d_one).max()}"
    assert np.array_equal(g_chunked, g_one)


def test_nice_levels_are_round_and_leave_out_zero():
    levels = pictures.nice_levels(-0.5, 1.5)
    # 2 m / 10 lines: a 0.2 m step, despite 2 * 0.1 < 0.2 in floats; 0 left out for the bold line.
    expected = np.array([-0.4, -0.2, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4])
    assert levels.shape == expected.shape and np.allclose(levels, expected), levels
    assert np.allclose(pictures.nice_levels(0.013, 0.047), [0.015, 0.02, 0.025, 0.03, 0.035, 0.04, 0.045])
    assert len(pictures.nice_levels(1.0, 1.0)) == 0


def test_level_set_mesh_of_sphere_lies_on_sphere(field):
    resolution, padding = 40, 1.1
    mesh = level_sets.level_set_mesh(field, CENTRE, RADIUS, resolution=resolution, padding=padding)
    cell = 2 * padding * RADIUS / (resolution - 1)
    error = np.abs(np.linalg.norm(mesh.vertices - CENTRE, axis=1) - RADIUS)
    worst = int(np.argmax(error))
    assert error[worst] < cell, f"vertex {mesh.vertices[worst]} is {error[worst]:.4g} m off, cell {cell:.4g} m"
    assert mesh.is_watertight
    # Faces wound outwards: positive volume close to the sphere's.
    assert mesh.volume == pytest.approx(4 / 3 * np.pi * RADIUS ** 3, rel=0.03)


def test_level_set_mesh_at_a_positive_level_is_a_larger_sphere(field):
    mesh = level_sets.level_set_mesh(field, CENTRE, RADIUS, level=0.05, resolution=32, padding=1.5)
    radii = np.linalg.norm(mesh.vertices - CENTRE, axis=1)
    assert np.abs(radii - (RADIUS + 0.05)).max() < 2 * 1.5 * RADIUS / 31


def test_level_set_mesh_raises_when_the_level_is_never_crossed(field):
    with pytest.raises(RedsdfError, match="level -10 m is not crossed"):
        level_sets.level_set_mesh(field, CENTRE, RADIUS, level=-10.0, resolution=8)


def test_level_set_points_lie_on_the_level(field):
    points = level_sets.level_set_points(field, CENTRE, RADIUS, level=0.2, count=3000, seed=3)
    assert points.ndim == 2 and points.shape[1] == 3
    assert len(points) > 2900, f"only {len(points)} of 3000 points converged"
    error = np.abs(np.linalg.norm(points - CENTRE, axis=1) - (RADIUS + 0.2))
    assert error.max() < 1e-3, f"point {points[np.argmax(error)]} is {error.max():.3g} m off the level set"
    # Spread over the whole sphere, not bunched on one side.
    assert np.abs((points - CENTRE).mean(axis=0)).max() < 0.05


def test_level_set_points_are_reproducible_by_seed(field):
    a = level_sets.level_set_points(field, CENTRE, RADIUS, count=200, seed=5)
    b = level_sets.level_set_points(field, CENTRE, RADIUS, count=200, seed=5)
    c = level_sets.level_set_points(field, CENTRE, RADIUS, count=200, seed=6)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_project_to_level_drops_points_with_zero_gradient():
    class Flat(Field):
        body_name = "flat"

        def _query(self, x, q):
            return torch.ones(len(x)), torch.zeros(len(x), 3)

    moved, residual = level_sets.project_to_level(Flat(), np.zeros((4, 3)), level=0.0)
    assert np.array_equal(moved, np.zeros((4, 3)))
    assert np.isnan(residual).all()
    with pytest.raises(RedsdfError, match="no point reached"):
        level_sets.level_set_points(Flat(), np.zeros(3), 1.0, count=10)


def test_slice_image_draws_the_field(field, body, tmp_path):
    import matplotlib.image

    out = pictures.slice_image(field, tmp_path / "slice.png", CENTRE, RADIUS, axis="y", offset=CENTRE[1],
                               resolution=40, body=body)
    assert out == tmp_path / "slice.png" and out.stat().st_size > 1000
    pixels = matplotlib.image.imread(out)
    assert pixels.ndim == 3 and pixels.shape[0] > 100 and pixels.shape[1] > 100
    colours = np.unique(pixels[..., :3].reshape(-1, 3), axis=0)
    assert len(colours) > 50, f"only {len(colours)} distinct colours"
    assert _no_temporaries(tmp_path) == []
    # The bold black 0-level: a plane that misses the sphere (same extent, same labels) has far fewer black pixels.
    missed = pictures.slice_image(field, tmp_path / "missed.png", CENTRE, RADIUS, axis="y", offset=CENTRE[1] + 0.3,
                                  resolution=40, body=body)
    black_hit = int((pixels[..., :3].max(axis=-1) < 0.1).sum())
    black_missed = int((matplotlib.image.imread(missed)[..., :3].max(axis=-1) < 0.1).sum())
    assert black_hit > black_missed + 500, f"black pixels: {black_hit} through the sphere, {black_missed} beside it"


def test_slice_image_rejects_a_bad_axis(field, tmp_path):
    with pytest.raises(InputError, match="axis must be one of x, y, z"):
        pictures.slice_image(field, tmp_path / "bad.png", CENTRE, RADIUS, axis="w")
    assert list(tmp_path.iterdir()) == []


def test_body_section_of_sphere_is_a_circle(body):
    lines = pictures._body_section(body, "z", float(CENTRE[2]))
    assert len(lines) == 1
    radii = np.linalg.norm(lines[0] - CENTRE[:2], axis=1)
    assert np.abs(radii - RADIUS).max() < 0.02 * RADIUS  # icosphere level 3 is within 1 % of the sphere


def test_zoom_point_is_on_the_sphere_facing_x(body):
    point = pictures.zoom_point(body)
    direction = (point - CENTRE) / np.linalg.norm(point - CENTRE)
    assert direction[0] > 0.95, direction
    assert abs(np.linalg.norm(point - CENTRE) - RADIUS) < 0.02 * RADIUS


def test_render_mesh_decimates_and_writes(field, tmp_path):
    import matplotlib.image

    mesh = level_sets.level_set_mesh(field, CENTRE, RADIUS, resolution=40)
    assert len(mesh.faces) > 2000
    out = pictures.render_mesh(mesh, tmp_path / "mesh.png", title="sphere", max_faces=1000)
    pixels = matplotlib.image.imread(out)[..., :3]
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 20  # shaded, not one flat colour
    assert len(pictures._decimate(mesh, 1000).faces) <= 1000


def test_save_points_ply_round_trips(tmp_path):
    points = np.random.default_rng(0).normal(size=(50, 3))
    out = level_sets.save_points_ply(points, tmp_path / "cloud.ply")
    loaded = trimesh.load(out)
    assert np.allclose(np.asarray(loaded.vertices), points, atol=1e-6)
    assert _no_temporaries(tmp_path) == []
    with pytest.raises(InputError, match=r"shape \(N, 3\)"):
        level_sets.save_points_ply(np.zeros((4, 2)), tmp_path / "bad.ply")


def test_write_pictures_writes_the_standard_set(field, body, tmp_path):
    out_dir = tmp_path / "pictures"
    written = pictures.write_pictures(field, body, out_dir, resolution=24, mesh_resolution=24, point_count=500)
    names = ["slice_x.png", "slice_y.png", "slice_z.png", "slice_z_zoom.png", "zero_level.ply", "zero_level.png",
             "level_0.20.ply", "level_0.20.png"]
    assert [p.name for p in written] == names
    assert sorted(p.name for p in out_dir.iterdir()) == sorted(names)  # nothing else, no temporaries
    assert all(p.stat().st_size > 0 for p in written)
    mesh = trimesh.load(out_dir / "zero_level.ply")
    assert np.abs(np.linalg.norm(mesh.vertices - CENTRE, axis=1) - RADIUS).max() < 2 * 2.2 * RADIUS / 23
    cloud = trimesh.load(out_dir / "level_0.20.ply")
    assert np.abs(np.linalg.norm(cloud.vertices - CENTRE, axis=1) - (RADIUS + 0.2)).max() < 1e-3


def test_pictures_stay_headless(tmp_path):
    """Importing the module loads no plotting library; drawing never loads pyplot (which could pick a GUI)."""
    script = f"""
import sys
import numpy as np
from redsdf.evaluation import pictures
assert "matplotlib" not in sys.modules and "skimage" not in sys.modules, "heavy import at module level"
sys.path.insert(0, {str(Path(__file__).parent)!r})
from test_pictures import SphereField, CENTRE, RADIUS
pictures.slice_image(SphereField(), {str(tmp_path / "s.png")!r}, CENTRE, RADIUS, resolution=8)
assert "matplotlib.pyplot" not in sys.modules, "pyplot was imported"
"""
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]


def test_project_to_level_gives_up_points_thrown_far():
    class Shallow(Field):
        """d = 2e-6 x + 1: reaching the level -1e6 m takes a Newton step of 5e11 m, past the 1000 km limit."""

        body_name = "shallow"

        def _query(self, x, q):
            gradient = torch.zeros(len(x), 3)
            gradient[:, 0] = 2e-6
            return 2e-6 * x[:, 0] + 1.0, gradient

    moved, residual = level_sets.project_to_level(Shallow(), np.zeros((3, 3)), level=-1e6, iterations=3)
    assert np.isnan(residual).all(), residual
    assert np.isfinite(moved).all()
