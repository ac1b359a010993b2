"""Augmentation along normals, point weights, and the dataset on disk."""

import json

import numpy as np
import pytest
import trimesh

from redsdf.data.augment import along_normals, downsample, levels_for
from redsdf.data.dataset import ROW, Dataset, DatasetWriter, SurfaceDataConfig, build_static, make_rows
from redsdf.errors import DatasetError
from redsdf.geometry.bodies import Body
from redsdf.data.surface import sample_dense


def test_sphere_keeps_levels_inside_radius_and_rejects_past_centre():
    # Exact radial normals on a sphere of radius 0.3 m: every level above -0.3 m keeps its start point as
    # the nearest surface point; -0.4 m passes through the centre and lands nearer the far side.
    rng = np.random.default_rng(0)
    normals = rng.normal(size=(4000, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    points = 0.3 * normals
    levels = np.array([0.0, 0.01, 0.1, 1.0, -0.05, -0.2, -0.29, -0.4])
    rows = along_normals(points, normals, levels)
    kept = {float(level): (rows.distance == level).sum() / len(points) for level in levels}
    assert all(kept[level] == 1.0 for level in (0.0, 0.01, 0.1, 1.0, -0.05, -0.2, -0.29)), kept
    assert kept[-0.4] == 0.0, kept
    np.testing.assert_allclose(np.linalg.norm(rows.x, axis=1) - 0.3, rows.distance, atol=1e-12)
    np.testing.assert_allclose(rows.weight, len(levels) / (len(levels) - 1))


def test_weights_are_levels_over_kept_per_point(box_body):
    points, normals = sample_dense(box_body, 3000, seed=1)
    levels = np.array([0.0, 0.02, -0.02, -0.06])
    rows = along_normals(points, normals, levels)
    kept = np.bincount(rows.source, minlength=len(points))
    np.testing.assert_allclose(rows.weight, len(levels) / kept[rows.source])
    # The box is 0.1 m thick: -0.06 m crosses the mid-plane from every face, so at most 3 levels are kept.
    assert kept.max() <= 3 and rows.weight.min() >= 4 / 3
    assert not np.any(rows.distance == -0.06)


def test_thin_plate_loses_deep_levels_but_keeps_shallow_ones():
    plate = Body("plate", (trimesh.creation.box(extents=(0.1, 0.1, 0.01)),))
    points, normals = sample_dense(plate, 20000, seed=2)  # spacing under 1 mm, well below the thickness
    rows = along_normals(points, normals, np.array([0.0, 0.003, -0.003, -0.008, 0.05]))
    on_faces = np.abs(np.abs(normals[:, 2]) - 1) < 1e-9
    big_faces = on_faces[rows.source]
    assert np.any(rows.distance[big_faces] == -0.003)
    assert not np.any(rows.distance[big_faces] == -0.008)  # deeper than half the 1 cm thickness
    assert np.any(rows.distance[big_faces] == 0.05)  # outward levels survive on the big faces


def test_levels_scale_with_size():
    np.testing.assert_allclose(levels_for(0.1)[1:4], levels_for(1.0)[1:4] / 10)


def test_downsample_is_uniform_and_seeded(sphere_body):
    points, normals = sample_dense(sphere_body, 2000, seed=0)
    rows = along_normals(points, normals, np.array([0.0, 0.01, 0.02]))
    half = downsample(rows, 0.5, seed=3)
    assert len(half) == round(len(rows) * 0.5)
    np.testing.assert_array_equal(half.x, downsample(rows, 0.5, seed=3).x)
    with pytest.raises(ValueError):
        downsample(rows, 0.0)


def _write(tmp_path, rows, name="ds"):
    writer = DatasetWriter(tmp_path / name, {"name": "b"}, (), {})
    writer.add_shard(0, rows[: len(rows) // 2])
    writer.add_shard(1, rows[len(rows) // 2:])
    return writer.finish(np.zeros((1, 0)))


def test_dataset_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(0)
    n = 1001
    rows = make_rows(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=n), rng.uniform(1, 2, n),
                     np.arange(n))
    ds = _write(tmp_path, rows)
    again = Dataset(ds.path)
    assert len(again) == n
    np.testing.assert_array_equal(again.take(np.arange(n)), rows)
    picked = np.array([3, 500, 501, 1000])
    np.testing.assert_array_equal(again.take(picked), rows[picked])
    again.verify()


def test_incomplete_and_truncated_datasets_are_refused(tmp_path):
    rows = make_rows(np.zeros((100, 3)), np.zeros((100, 3)), np.zeros(100), np.ones(100), np.arange(100))
    writer = DatasetWriter(tmp_path / "partial", {"name": "b"}, (), {})
    writer.add_shard(0, rows)
    with pytest.raises(DatasetError, match="incomplete"):
        Dataset(tmp_path / "partial")
    ds = _write(tmp_path, rows, "full")
    shard = ds.path / "shard-00001.npy"
    shard.write_bytes(shard.read_bytes()[:-40])
    with pytest.raises(DatasetError, match="truncated|match"):
        Dataset(ds.path)
    (ds.path / "meta.json").write_text("{not json")
    with pytest.raises(DatasetError, match="corrupted"):
        Dataset(ds.path)


def test_writer_resumes_listing_existing_shards(tmp_path):
    rows = make_rows(np.zeros((10, 3)), np.zeros((10, 3)), np.zeros(10), np.ones(10), np.arange(10))
    first = DatasetWriter(tmp_path / "d", {"name": "b"}, (), {})
    first.add_shard(0, rows)
    second = DatasetWriter(tmp_path / "d", {"name": "b"}, (), {})
    assert second.done_shards == {0}
    second.add_shard(1, rows)
    assert len(second.finish(np.zeros((1, 0)))) == 20


def test_split_by_surface_point_never_shares_a_source(sphere_body, tmp_path):
    ds = build_static(sphere_body, tmp_path / "sphere", SurfaceDataConfig(surface_points=3000))
    split = ds.split(seed=0)
    sources = ds.column("source")
    train, val, test = (set(sources[s]) for s in (split.train, split.val, split.test))
    assert split.by == "source"
    assert not (train & val) and not (train & test) and not (val & test)
    assert abs(len(split.train) / len(ds) - 0.8) < 0.03
    assert len(split.train) + len(split.val) + len(split.test) == len(ds)
    meta = json.loads((ds.path / "meta.json").read_text())
    assert meta["complete"] and meta["body"]["name"] == "sphere" and len(meta["info"]["levels"]) == 22
    assert ds.take(np.arange(3)).dtype == ROW


def test_exact_labels_keep_every_level_of_a_thin_plate_with_its_true_distance(tmp_path):
    """Issue 9: with exact labels no level is rejected; a row pushed through a 2 cm plate is labelled with its
    distance to the far side, not with its level."""
    from redsdf.geometry.exact import ExactDistance

    plate = Body("plate", (trimesh.creation.box(extents=(0.4, 0.4, 0.02)),))
    config = SurfaceDataConfig(surface_points=3000, levels=(0.0, 0.005, -0.005, -0.015, -0.03), far_fraction=0.0)
    exact = build_static(plate, tmp_path / "exact", config)
    level = build_static(plate, tmp_path / "level", SurfaceDataConfig(**{**config.__dict__, "labels": "level"}))
    rows = exact.take(np.arange(len(exact)))
    assert len(exact) == 5 * len(np.unique(rows["source"])) > len(level)  # every (point, level) pair kept
    off = rows["distance"] != 0
    truth, gradient = ExactDistance(plate)(rows["x"][off].astype(np.float64))
    np.testing.assert_allclose(rows["distance"][off], truth, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(rows["normal"][off], axis=1), 1.0, atol=1e-5)
    assert rows["distance"].min() > -0.0101  # nothing deeper than half the plate's thickness
    top = (rows["normal"][:, 2] > 0.99) & np.isclose(rows["x"][:, 2], 0.01 - 0.03, atol=1e-6)
    np.testing.assert_allclose(rows["distance"][top], 0.01, atol=1e-5)  # 3 cm down from the top: 1 cm below it
    assert (rows["weight"] == 1).all()


def test_near_rows_lie_around_the_surface_exactly_labelled_with_their_own_sources(tmp_path, sphere_body):
    from redsdf.geometry.exact import ExactDistance

    config = SurfaceDataConfig(surface_points=2000, levels=(0.0, 0.01), far_fraction=0.0, near_fraction=1.0)
    dataset = build_static(sphere_body, tmp_path / "d", config)
    rows = dataset.take(np.arange(len(dataset)))
    near = rows[2 * 2000:]  # after the two levels' rows
    assert len(near) == 2 * 2000
    truth, _ = ExactDistance(sphere_body)(near["x"].astype(np.float64))
    np.testing.assert_allclose(near["distance"], truth, atol=1e-6)
    sigma = np.std(near["distance"])  # offsets of 0.03 r and 0.01 r, r = 0.3 m: about 7 mm overall
    assert 0.003 < sigma < 0.012 and abs(np.mean(near["distance"])) < 1e-3
    assert len(np.intersect1d(near["source"], rows["source"][:4000])) == 0
    with pytest.raises(ValueError, match="needs labels='exact'"):
        SurfaceDataConfig(near_fraction=0.5, labels="level")
