"""The command line end to end on tiny budgets, and every kind of bad input it must turn into one line.

Commands run in-process through ``redsdf.cli.main`` (it returns the exit code) except where the installed
entry point itself is under test. One small box, its dataset and a tiny model are made once per module.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

import redsdf
from redsdf.cli import main
from redsdf.errors import CheckpointError, InputError

HALF = np.array([0.15, 0.1, 0.05])  # half extents of the test box, metres
DATA_ARGS = ["--points", "1500"]
TRAIN_ARGS = ["--epochs", "2", "--steps-per-epoch", "2", "--batch-size", "128", "--hidden", "32", "--layers", "3",
              "--quiet"]
EVAL_ARGS = ["--points", "1000", "--no-chamfer"]
PLOT_ARGS = ["--resolution", "24", "--mesh-resolution", "24"]
PICTURES = ("slice_x.png", "slice_y.png", "slice_z.png", "slice_z_zoom.png", "zero_level.ply", "zero_level.png",
            "level_0.20.ply", "level_0.20.png")  # write_pictures' documented files, in its order


def run(capsys, *argv) -> tuple[int, str, str]:
    """Run the CLI in-process; exit code, stdout, stderr."""
    capsys.readouterr()  # drop whatever earlier steps printed
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code: int, err: str, *words: str) -> str:
    """A non-zero exit and exactly one stderr line, 'redsdf: error: ...', naming each of ``words``."""
    lines = err.splitlines()
    assert code != 0, f"exit code 0, stderr {err!r}"
    assert len(lines) == 1, f"stderr has {len(lines)} lines, expected 1:\n{err}"
    assert lines[0].startswith("redsdf: error: "), lines[0]
    for word in words:
        assert word.lower() in lines[0].lower(), f"{word!r} not in {lines[0]!r}"
    return lines[0]


def box_distance(x: np.ndarray, half: np.ndarray = HALF) -> np.ndarray:
    """(N,) exact signed distance to the axis-aligned box of half extents ``half`` at the origin, metres."""
    q = np.abs(x) - half
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def box_normal(x: np.ndarray, half: np.ndarray = HALF) -> np.ndarray:
    """(N, 3) outward normal of the face nearest to each surface point."""
    axis = np.argmax(np.abs(x) - half, axis=1)
    normal = np.zeros_like(x)
    rows = np.arange(len(x))
    normal[rows, axis] = np.sign(x[rows, axis])
    return normal


def worst(values: np.ndarray, where: np.ndarray) -> str:
    i = int(np.argmax(values))
    return f"worst {values[i]:.3g} at row {i}, {np.round(where[i], 4).tolist()}"


def looks_complete(folder: Path) -> list[str]:
    """Files in ``folder`` that a reader would take for finished output (empty when nothing is)."""
    if not folder.exists():
        return []
    found = [p.name for p in folder.iterdir() if p.name in ("model.json", "model.safetensors", "eval.json")]
    meta = folder / "meta.json"
    if meta.exists() and json.loads(meta.read_text()).get("complete"):
        found.append("meta.json (complete)")
    return found


def all_rows(data: Path) -> np.ndarray:
    from redsdf.data.dataset import Dataset

    dataset = Dataset(data)
    return dataset.take(np.arange(len(dataset)))


# --- shared inputs, made once ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cli")


@pytest.fixture(scope="module")
def box_mesh(work) -> Path:
    path = work / "box.stl"
    trimesh.creation.box(extents=2 * HALF).export(path)
    return path


@pytest.fixture(scope="module")
def other_mesh(work) -> Path:
    path = work / "other.stl"
    trimesh.creation.box(extents=(0.2, 0.2, 0.2)).export(path)
    return path


@pytest.fixture(scope="module")
def data(work, box_mesh) -> Path:
    out = work / "data"
    assert main(["data", "mesh", str(box_mesh), "--out", str(out), *DATA_ARGS]) == 0
    return out


@pytest.fixture(scope="module")
def model(work, data) -> Path:
    out = work / "model"
    assert main(["train", str(data), "--out", str(out), *TRAIN_ARGS]) == 0
    return out


@pytest.fixture(scope="module")
def surface_model(work, model) -> Path:
    """The tiny model with f shifted down by 6 cm, so that its field surely crosses 0 around the box.

    Four training steps of a 32-wide network usually leave the field positive everywhere around this 10 cm
    thin box, and a 0-level set is what Chamfer and the 0-level pictures need; shifting the output bias
    gives one without training longer (the fixture checks that it does).
    """
    from redsdf.model import checkpoint

    loaded = redsdf.load(model)
    loaded.net.f_out.bias.data -= 0.06 / float(loaded.net.length)
    out = checkpoint.save(loaded, work / "surface_model")
    shifted = redsdf.load(out)
    d_centre = shifted.distance(np.zeros((1, 3)))[0][0]
    d_corner = shifted.distance(1.1 * np.array([[0.19, 0.19, 0.19]]))[0][0]
    assert d_centre < 0 < d_corner, f"shifted field does not cross 0: {d_centre} at the centre, {d_corner} outside"
    return out


@pytest.fixture(scope="module")
def fitted(work) -> Path:
    out = work / "fit_table"
    assert main(["fit", "table", "--out", str(out), "--budget", "tiny", "--quiet"]) == 0
    return out


# --- 1. end to end ------------------------------------------------------------------------------------------

def test_data_mesh_dense_writes_rows_at_their_true_distance(capsys, work, box_mesh):
    out = work / "dense_check"
    code, stdout, err = run(capsys, "data", "mesh", box_mesh, "--out", out, *DATA_ARGS)
    assert code == 0, err
    rows = all_rows(out)
    assert f"wrote {len(rows)} rows for 'box'" in stdout, stdout
    meta = json.loads((out / "meta.json").read_text())
    assert meta["complete"] is True and meta["info"]["route"] == "dense" and meta["info"]["surface_points"] == 1500
    surface = rows[rows["distance"] == 0]
    assert len(surface) == 1500, f"{len(surface)} level-0 rows, expected one per surface point"
    off = np.abs(box_distance(surface["x"].astype(np.float64)))
    assert off.max() < 1e-6, f"surface rows off the box: {worst(off, surface['x'])}"
    cos = np.einsum("ij,ij->i", surface["normal"], box_normal(surface["x"].astype(np.float64)))
    assert (1 - cos).max() < 1e-5, f"normals not the face normals: {worst(1 - cos, surface['x'])}"
    # Outwards from a face of a convex box the closest point stays the start point: level targets are exact.
    levels = rows[rows["source"] < 1500]
    outside = levels[levels["distance"] > 0]
    error = np.abs(box_distance(outside["x"].astype(np.float64)) - outside["distance"])
    assert len(outside) > 0 and error.max() < 1e-5, f"outside targets off: {worst(error, outside['x'])}"
    # Rows beyond the levels (if any) are labelled by the distance to the point cloud: never below the true
    # distance, and above it by at most about the spacing of 1500 points on the box (about 1.2 cm).
    far = rows[rows["source"] >= 1500]
    if len(far):
        excess = far["distance"] - box_distance(far["x"].astype(np.float64))
        assert excess.min() > -1e-6, f"far target below the true distance: {worst(-excess, far['x'])}"
        assert excess.max() < 0.02, f"far target too large: {worst(excess, far['x'])}"


def test_data_mesh_sensor_route_sees_the_box_surface(capsys, work, box_mesh):
    out = work / "sensor"
    code, stdout, err = run(capsys, "data", "mesh", box_mesh, "--out", out, "--route", "sensor", "--views", "3")
    assert code == 0, err
    meta = json.loads((out / "meta.json").read_text())
    assert meta["complete"] is True and meta["info"]["route"] == "sensor"
    assert meta["info"]["config"]["views"] == 3
    surface = all_rows(out)
    surface = surface[surface["distance"] == 0]
    assert len(surface) > 1000, f"only {len(surface)} surface points from 3 cameras"
    x = surface["x"].astype(np.float64)
    off = np.abs(box_distance(x))
    assert off.max() < 1e-4, f"ray hits off the box: {worst(off, x)}"
    cos = np.einsum("ij,ij->i", surface["normal"], box_normal(x))
    assert np.median(cos) > 0.99 and (cos > 0.9).mean() > 0.95, (
        f"estimated normals: median cos {np.median(cos):.4f}, {(cos > 0.9).mean():.1%} within 26 degrees")


def test_train_writes_a_loadable_checkpoint_of_the_box(model, data, capsys):
    for name in ("model.safetensors", "model.json", "training_log.json"):
        assert (model / name).stat().st_size > 0, name
    metadata = json.loads((model / "model.json").read_text())
    assert metadata["body"]["name"] == "box" and metadata["body"]["source"].endswith("box.stl")
    assert metadata["architecture"]["hidden"] == 32 and metadata["architecture"]["layers"] == 3
    training = metadata["training"]
    assert training["config"]["epochs"] == 2 and training["config"]["batch_size"] == 128
    assert training["data_hash"] == json.loads((data / "meta.json").read_text())["hash"]
    log = json.loads((model / "training_log.json").read_text())
    assert [e["epoch"] for e in log] == [1, 2]


def test_eval_writes_a_report_with_the_three_bands(capsys, work, model, box_mesh):
    from redsdf.evaluation.evaluate import EvalConfig, evaluate
    from redsdf.geometry.bodies import load_body

    report_path, markdown = work / "eval" / "report.json", work / "eval" / "report.md"
    code, stdout, err = run(capsys, "eval", model, "--mesh", box_mesh, "--json", report_path, "--markdown", markdown,
                            *EVAL_ARGS)
    assert code == 0, err
    report = json.loads(report_path.read_text())
    assert report["body"] == "box" and "chamfer_mm" not in report
    for band in ("near", "mid", "far"):
        assert report[band]["points"] > 0 and np.isfinite(report[band]["mae_mm"]) and report[band]["mae_mm"] >= 0, \
            (band, report[band])
    assert 0 <= report["near"]["sign_accuracy"] <= 1, report["near"]
    assert np.isfinite(report["far"]["relative_error"]) and report["far"]["relative_error"] >= 0, report["far"]
    # --points 1000: 1000 near, 500 mid, 500 in the far ball and 250 beyond it (every one of them far)
    assert sum(report[b]["points"] for b in ("near", "mid", "far")) == report["all"]["points"] == 2250
    assert report["far_over_5r"]["points"] == 250  # exactly the shell beyond the ball of 5 r
    assert 0 <= report["dangerous_misses"]["share"] <= 1 and report["near"]["gradient_norm_mean"] > 0
    # The bands partition the points: the overall MAE is their point-weighted mean.
    weighted = sum(report[b]["mae_mm"] * report[b]["points"] for b in ("near", "mid", "far")) / 2250
    assert abs(weighted - report["all"]["mae_mm"]) < 1e-9 * report["all"]["mae_mm"], (weighted, report["all"])
    # --points 1000 means 1000 near, 500 mid and 500 far query points; the library gives the same numbers.
    expected = evaluate(redsdf.load(model), load_body(box_mesh),
                        config=EvalConfig(near_points=1000, mid_points=500, far_points=500, chamfer_resolution=0,
                                          seed=1))
    for band in ("near", "mid", "far"):
        assert report[band] == pytest.approx(expected[band], rel=1e-12, abs=0), band
    assert "| band |" in markdown.read_text() and markdown.read_text() in stdout


def test_eval_with_chamfer_reports_it(capsys, work, surface_model, box_mesh):
    report_path = work / "eval_chamfer.json"
    code, stdout, err = run(capsys, "eval", surface_model, "--mesh", box_mesh, "--json", report_path,
                            "--points", "1000")
    assert code == 0, err
    report = json.loads(report_path.read_text())
    # The shifted field's 0-level set is a blob around the box, no farther than its bounding sphere plus 6 cm.
    assert 0 < report["chamfer_mm"] < 1e3 * (np.linalg.norm(HALF) + 0.06), report["chamfer_mm"]
    assert "Chamfer distance" in stdout


def test_plot_writes_every_picture(capsys, work, surface_model):
    out = work / "pictures"
    code, stdout, err = run(capsys, "plot", surface_model, "--out", out, *PLOT_ARGS)  # mesh from the checkpoint
    assert code == 0, err
    assert [Path(line).name for line in stdout.splitlines()] == list(PICTURES), stdout
    for name in PICTURES:
        assert (out / name).stat().st_size > 0, name
    zero = trimesh.load(out / "zero_level.ply")
    assert len(zero.faces) > 0 and np.all(np.abs(zero.vertices) < 1.1 * np.linalg.norm(HALF) + 1e-6)


def test_fit_table_tiny_writes_model_report_and_pictures(fitted):
    for name in ("model.safetensors", "model.json", "eval.json", "eval.md", "fit_config.json"):
        assert (fitted / name).stat().st_size > 0, name
    for name in PICTURES:
        assert (fitted / "pictures" / name).stat().st_size > 0, name
    metadata = json.loads((fitted / "model.json").read_text())
    report = json.loads((fitted / "eval.json").read_text())
    assert metadata["body"]["name"] == "table" == report["body"]
    evaluation = metadata["evaluation"]
    for band in ("near", "mid", "far"):
        assert evaluation[band]["mae_mm"] == report[band]["mae_mm"], band
    assert evaluation["chamfer_mm"] == report["chamfer_mm"] and report["chamfer_mm"] > 0
    assert json.loads((fitted / "fit_config.json").read_text())["train"]["epochs"] == 2
    assert redsdf.load(fitted).metadata["evaluation"] == evaluation


def test_fit_again_reuses_the_data_and_the_finished_training(capsys, tmp_path, fitted):
    out = tmp_path / "fit_table"
    shutil.copytree(fitted, out)
    weights, report = (out / "model.safetensors").read_bytes(), json.loads((out / "eval.json").read_text())
    data_meta = (out / "data" / "meta.json").read_text()
    code, _, err = run(capsys, "fit", "table", "--out", out, "--budget", "tiny", "--quiet")
    assert code == 0, f"rerunning a finished fit failed: {err}"
    assert (out / "data" / "meta.json").read_text() == data_meta, "the dataset was rebuilt"
    assert (out / "model.safetensors").read_bytes() == weights, "a finished training changed when fit ran again"
    assert json.loads((out / "eval.json").read_text()) == report


def test_loaded_model_returns_numpy_distance_and_gradient(model):
    field = redsdf.load(model)
    x = np.random.default_rng(0).uniform(-0.3, 0.3, size=(50, 3))
    d, g = field.distance(x)
    assert isinstance(d, np.ndarray) and isinstance(g, np.ndarray)
    assert d.shape == (50,) and g.shape == (50, 3)
    assert np.isfinite(d).all() and np.isfinite(g).all()
    # Far away any ReDSDF is the distance to its centre x_c, whatever the training did (paper eq. 1-2).
    direction = np.random.default_rng(1).normal(size=(20, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    far = field.centre + 100.0 * direction
    d_far, g_far = field.distance(far)
    error = np.abs(d_far - 100.0) / 100.0
    assert error.max() < 1e-5, f"far distance off: {worst(error, far)}"
    cos = np.einsum("ij,ij->i", g_far, direction)
    assert (1 - cos).max() < 1e-5, f"far gradient not radial: {worst(1 - cos, far)}"


def test_installed_entry_point_runs_and_exits_with_status(work, model, box_mesh):
    entry = Path(sys.executable).with_name("redsdf")
    assert entry.exists(), f"no console script at {entry}"
    report_path = work / "subprocess_eval.json"
    done = subprocess.run([str(entry), "eval", str(model), "--mesh", str(box_mesh), "--json", str(report_path),
                           *EVAL_ARGS], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(report_path.read_text())["near"]["points"] > 0
    assert "Sign accuracy" in done.stdout
    missing = work / "no_such_mesh.stl"
    done = subprocess.run([sys.executable, "-m", "redsdf.cli", "data", "mesh", str(missing), "--out",
                           str(work / "never")], capture_output=True, text=True, timeout=120)
    assert_one_line_error(done.returncode, done.stderr, "not found", str(missing))
    assert done.returncode == 2 and not (work / "never").exists()


# --- 2. training resumes --------------------------------------------------------------------------------------

def test_train_again_with_the_same_settings_keeps_the_model(capsys, tmp_path, data):
    out = tmp_path / "model"
    code, _, err = run(capsys, "train", data, "--out", out, *TRAIN_ARGS)
    assert code == 0, err
    weights = (out / "model.safetensors").read_bytes()
    best = json.loads((out / "model.json").read_text())["training"]["best_epoch"]
    code, stdout, err = run(capsys, "train", data, "--out", out, *TRAIN_ARGS)
    assert code == 0, f"rerunning a finished training failed: {err}"
    assert f"best epoch {best}," in stdout, stdout
    assert (out / "model.safetensors").read_bytes() == weights, "a finished training changed when run again"
    assert redsdf.load(out).distance(np.zeros((3, 3)))[0].shape == (3,)


def test_interrupted_train_resumes_to_the_uninterrupted_result(capsys, tmp_path, data):
    args = [*TRAIN_ARGS[:1], "3", *TRAIN_ARGS[2:]]  # 3 epochs
    assert run(capsys, "train", data, "--out", tmp_path / "straight", *args)[0] == 0
    # --max-minutes 0 stops after the first step, as an interruption would.
    code, _, err = run(capsys, "train", data, "--out", tmp_path / "resumed", *args, "--max-minutes", "0")
    assert code == 0, err
    assert len(json.loads((tmp_path / "resumed" / "training_log.json").read_text())) == 1
    code, _, err = run(capsys, "train", data, "--out", tmp_path / "resumed", *args)
    assert code == 0, f"resuming an interrupted training failed: {err}"
    log = json.loads((tmp_path / "resumed" / "training_log.json").read_text())
    assert [e["epoch"] for e in log] == [1, 1, 2, 3]  # the first epoch in two parts
    straight, resumed = redsdf.load(tmp_path / "straight"), redsdf.load(tmp_path / "resumed")
    for name, value in straight.net.state_dict().items():
        diff = float((value - resumed.net.state_dict()[name]).abs().max()) if value.numel() else 0.0
        assert diff == 0, f"resumed weights differ from an uninterrupted run: {name} by {diff}"


def test_train_into_an_interrupted_training_with_other_settings_fails(capsys, tmp_path, data):
    out = tmp_path / "model"
    args = [*TRAIN_ARGS[:1], "3", *TRAIN_ARGS[2:]]
    assert run(capsys, "train", data, "--out", out, *args, "--max-minutes", "0")[0] == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    code, _, err = run(capsys, "train", data, "--out", out, *args, "--lr", "0.01")
    assert_one_line_error(code, err, "interrupted training", str(out))
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before, "the failed run wrote files"
    assert redsdf.load(out).metadata["training"]["config"]["lr"] == 0.001


# --- 3. bad input: one line, non-zero exit, nothing half-written ---------------------------------------------

def _bad_mesh(work: Path, kind: str) -> tuple[Path, str]:
    """A broken mesh file and a word its error must contain."""
    if kind == "missing":
        return work / "missing.stl", "not found"
    path = work / f"bad_{kind}"
    if kind == "empty":
        path = path.with_suffix(".stl")
        path.write_bytes(b"")
        return path, "empty"
    if kind == "garbage":
        path = path.with_suffix(".stl")
        path.write_bytes(np.random.default_rng(0).bytes(3000))
        return path, "mesh file"
    if kind == "vertices_only_ply":
        path = path.with_suffix(".ply")
        path.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                        "property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n")
        return path, "no faces"
    path = path.with_suffix(".obj")
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    return path, "no faces"


@pytest.mark.parametrize("command", ["data", "fit"])
@pytest.mark.parametrize("kind", ["missing", "empty", "garbage", "vertices_only_ply", "vertices_only_obj"])
def test_bad_mesh_is_one_line_and_writes_nothing(capsys, tmp_path, kind, command):
    mesh, word = _bad_mesh(tmp_path, kind)
    out = tmp_path / "out"
    argv = ["data", "mesh", mesh, "--out", out] if command == "data" else ["fit", mesh, "--out", out,
                                                                         "--budget", "tiny", "--quiet"]
    code, _, err = run(capsys, *argv)
    line = assert_one_line_error(code, err, word, str(mesh))
    if kind == "garbage":
        assert "cannot read" in line or "no faces" in line, line
    assert not out.exists(), f"{out} was created: {sorted(p.name for p in out.iterdir())}"


def test_eval_against_a_missing_mesh_writes_no_report(capsys, tmp_path, model):
    report = tmp_path / "report.json"
    code, _, err = run(capsys, "eval", model, "--mesh", tmp_path / "gone.stl", "--json", report, *EVAL_ARGS)
    assert_one_line_error(code, err, "not found", "gone.stl")
    assert not report.exists()


def _bad_dataset(tmp_path: Path, data: Path, kind: str) -> tuple[Path, str]:
    if kind == "not_a_dataset":
        folder = tmp_path / "just_a_folder"
        folder.mkdir()
        (folder / "notes.txt").write_text("hello")
        return folder, "not a redsdf dataset"
    folder = tmp_path / "copy"
    shutil.copytree(data, folder)
    meta = json.loads((folder / "meta.json").read_text())
    if kind == "truncated_shard":
        shard = folder / meta["shards"][0]["file"]
        shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])
        return folder, "truncated"
    if kind == "incomplete":
        meta["complete"] = False
        (folder / "meta.json").write_text(json.dumps(meta))
        return folder, "incomplete"
    del meta["shards"]  # a dataset's metadata with a field missing (hand-edited, or another version)
    (folder / "meta.json").write_text(json.dumps(meta))
    return folder, "meta.json"


@pytest.mark.parametrize("kind", ["not_a_dataset", "truncated_shard", "incomplete", "metadata_without_shards"])
def test_train_on_a_bad_dataset_is_one_line_and_writes_nothing(capsys, tmp_path, data, kind):
    folder, word = _bad_dataset(tmp_path, data, kind)
    out = tmp_path / "model"
    code, _, err = run(capsys, "train", folder, "--out", out, *TRAIN_ARGS)
    assert_one_line_error(code, err, word, str(folder))
    assert not out.exists() and looks_complete(out) == []


def _bad_checkpoint(tmp_path: Path, model: Path, kind: str) -> tuple[Path, str]:
    if kind == "missing_folder":
        return tmp_path / "no_model_here", "not found"
    folder = tmp_path / "copy"
    shutil.copytree(model, folder)
    weights, metadata = folder / "model.safetensors", folder / "model.json"
    if kind == "truncated_weights":
        weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])
        return folder, "truncated or corrupted"
    if kind == "missing_weights":
        weights.unlink()
        return folder, "missing"
    if kind == "garbage_metadata":
        metadata.write_bytes(np.random.default_rng(0).bytes(500))
        return folder, "corrupted"
    if kind == "truncated_metadata":
        metadata.write_text(metadata.read_text()[:300])
        return folder, "corrupted"
    values = json.loads(metadata.read_text())  # valid JSON with the right format tag, a required field missing
    del values["architecture"]
    metadata.write_text(json.dumps(values))
    return folder, "architecture"


@pytest.mark.parametrize("kind", ["missing_folder", "truncated_weights", "missing_weights", "garbage_metadata",
                                  "truncated_metadata", "metadata_without_architecture"])
def test_eval_of_a_bad_checkpoint_is_one_line_and_writes_no_report(capsys, tmp_path, model, box_mesh, kind):
    folder, word = _bad_checkpoint(tmp_path, model, kind)
    report = tmp_path / "report.json"
    code, _, err = run(capsys, "eval", folder, "--mesh", box_mesh, "--json", report, *EVAL_ARGS)
    assert_one_line_error(code, err, word, str(folder))
    assert not report.exists()


def test_eval_against_another_body_needs_force(capsys, tmp_path, model, other_mesh):
    report = tmp_path / "report.json"
    code, _, err = run(capsys, "eval", model, "--mesh", other_mesh, "--json", report, *EVAL_ARGS)
    assert_one_line_error(code, err, "'box'", "'other'", "--force")
    assert not report.exists()
    code, _, err = run(capsys, "eval", model, "--mesh", other_mesh, "--json", report, *EVAL_ARGS, "--force")
    assert code == 0, err
    assert json.loads(report.read_text())["body"] == "other"


# --- 4. the Python API's bad input ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def loaded(model):
    return redsdf.load(model)


def test_points_of_the_wrong_shape_raise_input_error(loaded):
    with pytest.raises(InputError, match=r"x must have shape \(N, 3\), got \(5, 2\)"):
        loaded.distance(np.zeros((5, 2)))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_points_with_nan_or_inf_raise_input_error(loaded, bad):
    x = np.zeros((5, 3))
    x[3, 1] = bad
    with pytest.raises(InputError, match=r"NaN or infinite.*row 3") as caught:
        loaded.distance(x)
    assert str(bad) in str(caught.value), str(caught.value)


def test_q_of_the_wrong_length_raises_input_error(loaded):
    with pytest.raises(InputError, match=r"q must have shape \(0,\).*'box'.*got \(3,\)"):
        loaded.distance(np.zeros((5, 3)), q=np.zeros(3))


def test_loading_for_another_body_raises_checkpoint_error(model):
    from redsdf.model import checkpoint

    with pytest.raises(CheckpointError, match=r"'box'.*'human'"):
        checkpoint.load(model, body="human")
