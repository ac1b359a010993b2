"""Per-configuration data at scale: rows know their configuration, shards are reproducible, a killed run resumes
without losing or duplicating anything, the same job runs on Ray, and training runs under torchrun (DDP)."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict

import numpy as np
import pytest

from conftest import assert_close
from redsdf.data.dataset import Dataset
from redsdf.data.generate import ArticulatedDataConfig, build_articulated, make_shard
from redsdf.geometry.articulated import ArticulatedBody
from redsdf.geometry.urdf import BodySpec

REDSDF = [sys.executable, "-m", "redsdf.cli"]
SMALL = dict(configs=6, surface_points=2000, configs_per_shard=2)


@pytest.fixture
def two_link(two_link_urdf):
    return ArticulatedBody(BodySpec(str(two_link_urdf)))


def test_rows_carry_their_configuration_and_labels_hold_at_it(two_link, tmp_path):
    dataset = build_articulated(two_link, tmp_path / "data", ArticulatedDataConfig(**SMALL), workers=1,
                                progress=False)
    assert dataset.configs.shape == (6, 2) and dataset.joint_names == ("shoulder", "elbow")
    rows = dataset.take(np.arange(len(dataset)))
    assert set(np.unique(rows["config"])) == set(range(6))
    assert not any(two_link.in_collision(q) for q in dataset.configs)
    for k, q in enumerate(dataset.configs[:2]):
        mine = rows[rows["config"] == k]
        truth, gradient = two_link.exact(mine["x"].astype(np.float64), q)
        assert_close(mine["distance"], truth, 1e-6, f"labels of configuration {k}")
        off_surface = np.abs(truth) > 1e-5  # on the surface the gradient of an edge or corner is a choice
        assert_close(mine["normal"][off_surface], gradient[off_surface], 1e-6, f"normals of configuration {k}")


def test_level_labels_are_the_papers(two_link, tmp_path):
    """With labels="level" every near-surface row is labelled with its level, as the authors did."""
    from redsdf.data.generate import PAPER_ROBOT_LEVELS

    dataset = build_articulated(two_link, tmp_path / "data", ArticulatedDataConfig(**SMALL, labels="level",
                                                                                     far_fraction=0), workers=1,
                                progress=False)
    labels = np.unique(dataset.take(np.arange(len(dataset)))["distance"])
    assert np.abs(labels[:, None] - np.array(PAPER_ROBOT_LEVELS, dtype=np.float32)[None]).min(axis=1).max() == 0


def test_shards_are_pure_functions_of_their_index(two_link_urdf):
    spec = BodySpec(str(two_link_urdf)).to_dict()
    config = asdict(ArticulatedDataConfig(**SMALL))
    first, second = make_shard(spec, config, 1), make_shard(spec, config, 1)
    assert np.array_equal(first[1], second[1]) and np.array_equal(first[2], second[2])


def _data_command(urdf, out, workers=1):
    return REDSDF + ["data", "urdf", str(urdf), "--configs", "24", "--configs-per-shard", "1", "--points", "3000",
                     "--workers", str(workers), "--out", str(out)]


def test_killed_generation_resumes_without_loss_or_duplicates(two_link_urdf, tmp_path):
    out = tmp_path / "data"
    process = subprocess.Popen(_data_command(two_link_urdf, out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    meta = out / "meta.json"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:  # kill it once a few shards are on disk
        if meta.exists() and len(json.loads(meta.read_text())["shards"]) >= 3:
            break
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    written = json.loads(meta.read_text())
    assert not written["complete"] and 3 <= len(written["shards"]) < 24
    kept = {s["index"]: s["sha256"] for s in written["shards"]}
    subprocess.run(_data_command(two_link_urdf, out, workers=2), check=True, capture_output=True)
    dataset = Dataset(out)
    dataset.verify()
    shards = {s["index"]: s["sha256"] for s in dataset.meta["shards"]}
    assert sorted(shards) == list(range(24))
    assert all(shards[k] == v for k, v in kept.items())  # shards made before the kill were kept as they were
    # The same as an uninterrupted run in one go.
    fresh = build_articulated(ArticulatedBody(BodySpec(str(two_link_urdf))), tmp_path / "fresh",
                              ArticulatedDataConfig(configs=24, configs_per_shard=1, surface_points=3000),
                              workers=1, progress=False)
    assert fresh.hash == dataset.hash


def test_generation_on_a_local_ray_instance_matches_local_processes(two_link, tmp_path):
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install 'redsdf[ray]'")
    config = ArticulatedDataConfig(**SMALL)
    local = build_articulated(two_link, tmp_path / "local", config, workers=1, progress=False)
    on_ray = build_articulated(two_link, tmp_path / "ray", config, ray_address="local", progress=False)
    assert on_ray.hash == local.hash


def test_training_under_torchrun_follows_the_single_process_run(two_link, tmp_path):
    from safetensors.numpy import load_file

    build_articulated(two_link, tmp_path / "data", ArticulatedDataConfig(**SMALL), workers=1, progress=False)
    options = ["--epochs", "2", "--steps-per-epoch", "3", "--batch-size", "256", "--hidden", "32", "--quiet",
               "--threads", "1"]
    subprocess.run(REDSDF + ["train", str(tmp_path / "data"), "--out", str(tmp_path / "one")] + options,
                   check=True, capture_output=True)
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-port",
                str(29500 + os.getpid() % 400), "-m", "redsdf.cli"]
    result = subprocess.run(torchrun + ["train", str(tmp_path / "data"), "--out", str(tmp_path / "two")] + options,
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.count("best epoch") == 1  # one process reports
    one, two = load_file(str(tmp_path / "one" / "model.safetensors")), load_file(str(tmp_path / "two" / "model.safetensors"))
    for name in one:
        assert_close(two[name], one[name], 1e-5, name)
