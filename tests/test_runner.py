"""Experiment folders cannot mix: a resumed run with other settings, code, model weights or method definitions is
refused, naming what differs; an interrupted run resumes with exactly the episodes it had not finished."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from redsdf.errors import InputError
from redsdf.experiments.runner import (CODES_FILE, LOCAL, CarryOver, check_setup, identity, machine,
                                      method_definitions, run_episodes)
from redsdf.experiments.store import SINGLE_FILE, EpisodeLog, method_file, read_episodes

CALLS: list[tuple[str, int]] = []


def _episode(setup: str, method: str, seed: int, trace: bool) -> dict:
    """A known outcome: the seed times the set-up's factor."""
    CALLS.append((method, seed))
    return {"method": method, "seed": seed, "value": seed * json.loads(setup)["factor"], "traced": trace}


def test_a_run_resumes_with_the_episodes_it_lacks_and_keeps_their_order(tmp_path):
    CALLS.clear()
    setup = json.dumps({"factor": 3})
    first = run_episodes(_episode, setup, ["a", "b"], [0, 1], tmp_path, workers=1, progress=False)
    assert [(r["method"], r["seed"], r["value"]) for r in first] == [("a", 0, 0), ("b", 0, 0), ("a", 1, 3),
                                                                    ("b", 1, 3)]
    with open(method_file(tmp_path, "a"), "a") as log:
        log.write('{"method": "a", "se')  # an episode cut short by an interrupt
    CALLS.clear()
    grown = run_episodes(_episode, setup, ["a", "b"], [0, 1, 2], tmp_path, workers=1, progress=False)
    assert sorted(CALLS) == [("a", 2), ("b", 2)]
    assert [r["value"] for r in grown] == [0, 0, 3, 3, 6, 6]
    assert [r["traced"] for r in grown[:2]] == [True, True]  # the first seed keeps its trace
    assert sorted(seed for _, seed in read_episodes(tmp_path)) == [0, 0, 1, 1, 2, 2], "the cut line is left behind"
    assert method_file(tmp_path, "a").read_text().splitlines()[-1].startswith('{"method": "a", "seed": 2')


def test_each_method_has_a_file_and_a_single_file_of_an_earlier_run_is_split(tmp_path):
    setup = json.dumps({"factor": 2})
    old = [{"method": m, "seed": s, "value": 2 * s, "traced": s == 0} for s in (0, 1) for m in ("a", "b:0.1:2")]
    (tmp_path / SINGLE_FILE).write_text("".join(json.dumps(r) + "\n" for r in old))
    assert set(read_episodes(tmp_path)) == {(r["method"], r["seed"]) for r in old}
    CALLS.clear()
    records = run_episodes(_episode, setup, ["a", "b:0.1:2"], [0, 1, 2], tmp_path, workers=1, progress=False)
    assert sorted(CALLS) == [("a", 2), ("b:0.1:2", 2)] and len(records) == 6
    assert not (tmp_path / SINGLE_FILE).exists()
    assert sorted(p.name for p in (tmp_path / "episodes").iterdir()) == ["a.jsonl", "b%3A0.1%3A2.jsonl"]
    for method in ("a", "b:0.1:2"):
        lines = [json.loads(line) for line in method_file(tmp_path, method).read_text().splitlines()]
        assert [(r["method"], r["seed"]) for r in lines] == [(method, 0), (method, 1), (method, 2)]


def test_a_log_appends_after_a_cut_line_on_a_line_of_its_own(tmp_path):
    path = method_file(tmp_path, "a")
    path.parent.mkdir()
    path.write_text('{"method": "a", "seed": 0}\n{"method": "a", "se')
    with EpisodeLog(tmp_path) as log:
        log.append({"method": "a", "seed": 1})
        log.append({"method": "a", "seed": 2})
    assert sorted(read_episodes(tmp_path)) == [("a", 0), ("a", 1), ("a", 2)]


def _setup_of(code: str) -> str:
    return json.dumps({"factor": 3, "identity": {"code": {"version": "0", "source_sha256": code}}})


def _played(setup: str, method: str, seed: int, trace: bool) -> dict:
    """What a record compares: the steps the episode ran (the set-up's factor times the seed)."""
    return {**_episode(setup, method, seed, trace), "steps": seed * json.loads(setup)["factor"]}


def _played_otherwise(setup: str, method: str, seed: int, trace: bool) -> dict:
    """Code that runs one step more from seed 1 on."""
    record = _played(setup, method, seed, trace)
    return {**record, "steps": record["steps"] + (seed >= 1)}


def test_other_code_continues_a_folder_only_after_replaying_its_episodes_alike(tmp_path):
    """The set-up's code differs: refused, then with carry_over the first seeds replayed and compared."""
    for folder in (tmp_path / "alike", tmp_path / "unlike"):
        run_episodes(_played, _setup_of("old"), ["a", "b"], [0, 1, 2], folder, workers=1, progress=False)
        assert {r["code"] for r in read_episodes(folder).values()} == {"old"}
        with pytest.raises(InputError, match=r"other code \(source old, this is new.*--carry-over N"):
            run_episodes(_played, _setup_of("new"), ["a", "b"], [0, 1, 2, 3], folder, workers=1, progress=False)
        assert not (folder / CODES_FILE).exists()
    CALLS.clear()
    records = run_episodes(_played, _setup_of("new"), ["a", "b"], [0, 1, 2, 3], tmp_path / "alike", workers=1,
                           progress=False, carry_over=2)
    assert sorted(CALLS) == sorted([("a", 0), ("a", 1), ("b", 0), ("b", 1), ("a", 3), ("b", 3)])
    assert [r["code"] for r in records] == ["old"] * 6 + ["new"] * 2
    adopted = json.loads((tmp_path / "alike" / CODES_FILE).read_text())
    assert adopted == {"new": {"version": "0", "replayed_alike": {"a": [0, 1], "b": [0, 1]}}}
    CALLS.clear()
    run_episodes(_played, _setup_of("new"), ["a"], [0, 1, 2, 3, 4], tmp_path / "alike", workers=1, progress=False)
    assert CALLS == [("a", 4)], "adopted: no replay, no carry_over needed"
    with pytest.raises(InputError, match=r"plays 2 of 4 replayed episodes .* otherwise \(a seed 1: steps; b seed 1"):
        run_episodes(_played_otherwise, _setup_of("new"), ["a", "b"], [0, 1, 2, 3], tmp_path / "unlike", workers=1,
                     progress=False, carry_over=2)
    assert not (tmp_path / "unlike" / CODES_FILE).exists() and len(read_episodes(tmp_path / "unlike")) == 6


def test_a_replay_refused_names_the_machine_the_held_episodes_ran_on(tmp_path):
    """Each record names its machine's CPU; a replay that differs from episodes of another CPU says so, as the
    likely cause (an episode replays alike only on the kind of CPU that ran it)."""
    run_episodes(_played, _setup_of("old"), ["a"], [0, 1], tmp_path, workers=1, progress=False)
    assert {r["machine"] for r in read_episodes(tmp_path).values()} == {machine()} and machine()
    with pytest.raises(InputError) as same_machine:
        run_episodes(_played_otherwise, _setup_of("new"), ["a"], [0, 1, 2], tmp_path, workers=1, progress=False,
                     carry_over=2)
    assert "ran on" not in str(same_machine.value)
    path = method_file(tmp_path, "a")
    path.write_text(path.read_text().replace(json.dumps(machine()), '"Another CPU"'))
    with pytest.raises(InputError, match=r"plays 1 of 2 .*held episodes ran on Another CPU, this is .*kind of CPU"):
        run_episodes(_played_otherwise, _setup_of("new"), ["a"], [0, 1, 2], tmp_path, workers=1, progress=False,
                     carry_over=2)


def test_other_code_reads_a_folder_holding_every_episode_asked_for_and_runs_none(tmp_path):
    """A kept folder's table from any checkout: all its episodes held, other code replays and adds nothing (its
    episodes would differ here: ``_played_otherwise``); the presets are still checked, and one missing episode
    asks for the replay again."""
    definitions = {"a": {"kappa": 0.1}, "b": {"kappa": 0.2}}
    run_episodes(_played, _setup_of("old"), ["a", "b"], [0, 1, 2], tmp_path, workers=1, progress=False,
                 definitions=definitions)
    files = {path: path.read_bytes() for path in tmp_path.rglob("*") if path.is_file()}
    CALLS.clear()
    records = run_episodes(_played_otherwise, _setup_of("new"), ["a"], [0, 1, 2], tmp_path, workers=1,
                           progress=False, definitions={"a": {"kappa": 0.1}})
    assert CALLS == [] and [(r["seed"], r["steps"], r["code"]) for r in records] == [(0, 0, "old"), (1, 3, "old"),
                                                                                      (2, 6, "old")]
    assert {path: path.read_bytes() for path in tmp_path.rglob("*") if path.is_file()} == files
    with pytest.raises(InputError, match="defined otherwise"):
        run_episodes(_played, _setup_of("new"), ["a"], [0, 1], tmp_path, workers=1, progress=False,
                     definitions={"a": {"kappa": 0.3}})
    with pytest.raises(InputError, match="other code.*--carry-over N"):
        run_episodes(_played, _setup_of("new"), ["a"], [0, 1, 2, 3], tmp_path, workers=1, progress=False)
    assert CALLS == []


def test_a_carry_over_asked_for_replays_a_folder_holding_every_episode_and_keeps_the_code(tmp_path):
    """The check that a checkout's code plays a kept folder's episodes, with nothing left to run: the replay, its
    code kept in codes.json if alike (no episode added), refused if not."""
    run_episodes(_played, _setup_of("old"), ["a", "b"], [0, 1, 2], tmp_path, workers=1, progress=False)
    with pytest.raises(InputError, match="plays"):
        run_episodes(_played_otherwise, _setup_of("otherwise"), ["a", "b"], [0, 1, 2], tmp_path, workers=1,
                     progress=False, carry_over=2)
    assert not (tmp_path / CODES_FILE).exists()
    CALLS.clear()
    records = run_episodes(_played, _setup_of("new"), ["a", "b"], [0, 1, 2], tmp_path, workers=1, progress=False,
                           carry_over=2)
    assert sorted(CALLS) == [("a", 0), ("a", 1), ("b", 0), ("b", 1)]
    assert json.loads((tmp_path / CODES_FILE).read_text())["new"]["replayed_alike"] == {"a": [0, 1], "b": [0, 1]}
    assert len(records) == 6 and {r["code"] for r in records} == {"old"} and len(read_episodes(tmp_path)) == 6


def test_another_setup_is_refused_naming_what_differs(tmp_path):
    check_setup(tmp_path, json.dumps({"task": {"drive": "position"}, "threads": 1}))
    check_setup(tmp_path, json.dumps({"threads": 1, "task": {"drive": "position"}}))  # the same, reordered
    with pytest.raises(InputError, match=r"\(task differ"):
        check_setup(tmp_path, json.dumps({"task": {"drive": "velocity"}, "threads": 1}))


def test_where_a_machine_keeps_the_inputs_is_not_the_setup(tmp_path):
    """The set-up's ``LOCAL`` paths reach the episodes but are neither kept in setup.json nor compared, so that a
    folder moved to another checkout still takes the run that made it."""
    check_setup(tmp_path, json.dumps({"threads": 1, LOCAL: {"clips": "/one/checkout/clips"}}))
    check_setup(tmp_path, json.dumps({"threads": 1, LOCAL: {"clips": "/another/checkout/clips"}}))
    assert json.loads((tmp_path / "setup.json").read_text()) == {"threads": 1}
    with pytest.raises(InputError, match=r"\(threads differ"):
        check_setup(tmp_path, json.dumps({"threads": 2, LOCAL: {"clips": "/one/checkout/clips"}}))


def test_a_redefined_method_is_refused_and_a_new_one_is_kept(tmp_path):
    method_definitions(tmp_path, {"redsdf-task": {"kappa": 0.12}})
    method_definitions(tmp_path, {"redsdf-task": {"kappa": 0.12}, "none": {}})
    assert set(json.loads((tmp_path / "methods.json").read_text())) == {"redsdf-task", "none"}
    with pytest.raises(InputError, match="redsdf-task defined otherwise"):
        method_definitions(tmp_path, {"redsdf-task": {"kappa": 0.10}})


def test_identity_follows_the_weights_of_the_models(tmp_path):
    model = tmp_path / "model"
    model.mkdir()
    (model / "model.json").write_text('{"format": "redsdf-checkpoint"}')
    (model / "model.safetensors").write_bytes(b"weights")
    before = identity({"self": str(model), "none": ""})
    assert before == identity({"self": str(model), "none": ""})
    assert before["models"]["none"]["sha256"] is None and len(before["code"]["source_sha256"]) == 16
    (model / "model.safetensors").write_bytes(b"other weights")
    after = identity({"self": str(model), "none": ""})
    assert after["models"]["self"]["sha256"] != before["models"]["self"]["sha256"]
    assert after["code"] == before["code"]


def test_the_code_key_follows_the_code_not_its_documentation():
    from redsdf.experiments.runner import code_lines

    module = 'r"""A module, \u03b1."""\n\nimport math\n\n\ndef f(x):\n    """Half of ``x`` \u00b1 0."""\n' \
             '    # a comment\n    return x / 2  # trailing\n\n\nclass A:\n    """Doc."""; y = 1\n'
    assert code_lines(module) == 'import math\ndef f(x):\n    return x / 2  # trailing\nclass A:\n' \
                                 '    """Doc."""; y = 1'
    documented = module.replace("Half of", "One half of").replace("a comment", "why").replace("\n\n\n", "\n\n")
    assert code_lines(documented) == code_lines(module)
    assert code_lines(module.replace("x / 2", "x / 3")) != code_lines(module)


def test_metrics_on_hand_computed_episodes():
    """Step times, contact counts and the shared metrics of three made-up episodes, computed by hand."""
    from redsdf.experiments.runner import (LENIENT, collision_counts, control_metrics, lenient_mean, mean_ci,
                                          plus_minus, step_times)

    times = step_times([1.0, 2.0, 3.0, 4.0, 100.0], [2.0, 2.0, 2.0, 2.0, 2.0])
    assert times["distance_ms"] == 3.0 and times["distance_ms_mean"] == 22.0
    assert times["distance_ms_p95"] == pytest.approx(4.0 + 0.8 * 96.0), "numpy's linear percentile"
    assert times["step_ms"] == times["step_ms_mean"] == times["step_ms_p95"] == 2.0

    def episode(collision_depth, smoothness, faults, step_mean, deep_later=False):
        detail = None if collision_depth is None else {"depth_m": collision_depth}
        lenient = collision_depth is not None and (collision_depth > 0.001 or deep_later)
        return {"collision": detail is not None, "collision_detail": detail, "smoothness": smoothness,
                "faults": faults, "distance_ms": 1.0, "step_ms": step_mean, "distance_ms_mean": 1.0,
                "distance_ms_p95": 1.5, "step_ms_mean": step_mean, "step_ms_p95": 2 * step_mean,
                LENIENT: {"collision": lenient, "success": not lenient}}

    records = [episode(None, 1.0, 0, 2.0), episode(None, 3.0, 5, 4.0), episode(0.0004, 99.0, 0, 6.0),
               episode(0.002, 50.0, 1, 8.0), episode(0.0001, 7.0, 0, 2.0, deep_later=True)]
    assert collision_counts(records) == {"collisions": 3, "collisions_deep": 2}, \
        "the 1 mm rule counts the episode that ran on past 0.1 mm into a deeper contact, not the one at 0.4 mm"
    assert lenient_mean(records, "success") == mean_ci([1, 1, 1, 0, 0])
    assert collision_counts(records[:1] + [{"collision": False}])["collisions_deep"] is None, "an older record"
    metrics = control_metrics(records[:4])
    assert metrics["smoothness"] == mean_ci([1.0, 3.0]), "over the collision-free episodes"
    assert metrics["smoothness"][0] == 2.0 and metrics["smoothness"][1] == pytest.approx(1.96 * 2 ** 0.5 / 2 ** 0.5)
    assert metrics["faults"] == 6 and metrics["fault_episodes"] == 2
    assert metrics["step_ms"] == 5.0 and metrics["step_ms_p95"] == 10.0, "medians over the episodes"
    assert metrics["step_ms_mean"][0] == 5.0
    assert plus_minus(control_metrics(records[2:4])["smoothness"]) == "-", "no collision-free episode: no number"
    assert plus_minus(mean_ci([2.5])) == "2.50", "one episode: its value, no interval"


def test_a_paired_comparison_judges_both_methods_on_the_same_seeds():
    """A careful method finishes the hard seed 2 roughly, where the plain one collides: the table's means (each over
    its own contact-free episodes) make it look rougher; on the seeds neither touched anything it is as smooth."""
    from redsdf.experiments.runner import paired

    def run(method, seed, smoothness, collision=False, reached=5):
        return {"method": method, "seed": seed, "smoothness": smoothness, "collision": collision,
                "targets_reached": reached}

    episodes = [run("plain", 0, 1.0), run("plain", 1, 3.0), run("plain", 2, 0.5, collision=True, reached=1),
                run("careful", 0, 1.0), run("careful", 1, 3.0), run("careful", 2, 50.0), run("careful", 3, 9.0)]
    records = {(r["method"], r["seed"]): r for r in episodes}
    row = paired(records, "plain", "careful")
    assert row["seeds"] == 3 and row["free"] == 2, "seed 3 only one ran; seed 2 the plain method touched"
    assert row["collisions"] == {"plain": 1, "careful": 0}
    assert row["reached"]["plain"][0] == pytest.approx(11 / 3) and row["reached"]["careful"][0] == 5
    assert row["smoothness"]["careful"][0] == 2.0 and row["ratio"] == 1.0 and row["median_ratio"] == 1.0
    assert paired(records, "plain", "careful", seeds={0})["seeds"] == 1
    records[("careful", 1)] = run("careful", 1, 30.0, reached=6)  # one target more, and rougher for it
    assert paired(records, "plain", "careful")["ratio"] == pytest.approx(31 / 4)
    same = paired(records, "plain", "careful", same_reach=True)
    assert same["free"] == 1 and same["ratio"] == 1.0, "seed 1 reached differently: left out"
    assert same["collisions"] == row["collisions"], "contacts and targets over every seed still"
    with pytest.raises(InputError, match="no seed that both"):
        paired(records, "plain", "careful", seeds={3})


def test_a_method_is_found_in_the_first_folder_holding_it_or_in_the_one_named():
    from redsdf.experiments.runner import episodes_of

    before = {("a", 0): {"v": 1}, ("a", 1): {"v": 2}}
    after = {("a", 0): {"v": 3}, ("b", 0): {"v": 4}}
    assert episodes_of("a", [before, after]) == {0: {"v": 1}, 1: {"v": 2}}, "the first folder holding it"
    assert episodes_of("a@2", [before, after]) == {0: {"v": 3}}, "METHOD@K: the K-th folder, from 1"
    assert episodes_of("b", [before, after]) == {0: {"v": 4}}
    assert episodes_of("b@1", [before, after]) == {} and episodes_of("c", [before, after]) == {}


def test_paired_script_splits_a_pair_at_the_colon_between_two_held_methods(tmp_path):
    """``benchmarks/paired.py --pairs hands:0.15:3.0:redsdf-task``: method names may hold colons; the pair splits
    where both sides are methods the folder holds, and a pair of unknown methods is refused in one line."""
    def record(method, seed, smoothness):
        return {"method": method, "seed": seed, "smoothness": smoothness, "collision": False, "targets_reached": 7}

    rows = [record("hands:0.15:3.0", s, 2.0) for s in (0, 1)] + [record("redsdf-task", s, 1.0) for s in (0, 1)]
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (tmp_path / "setup.json").write_text(json.dumps({"identity": {"code": {"version": "x", "source_sha256": "y"}}}))
    script = Path(__file__).parents[1] / "benchmarks" / "paired.py"

    def paired_script(pair: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, str(script), str(tmp_path), "--pairs", pair], capture_output=True,
                              text=True)

    done = paired_script("hands:0.15:3.0:redsdf-task")
    assert done.returncode == 0, done.stderr
    assert "| hands:0.15:3.0 | redsdf-task | 2 | 0 / 0 |" in done.stdout and "| 0.50 | 0.50 |" in done.stdout
    refused = paired_script("hands:0.2:3.0:redsdf-task")
    assert refused.returncode != 0 and "is not A:B of two methods the folders hold" in refused.stderr


def test_a_reference_run_here_by_the_folders_code_stands_in_for_episodes_of_another_machine(tmp_path, capsys):
    """The folder's episodes came from another CPU's arithmetic (``_played_otherwise`` standing in for it): the
    same code replaying them here differs, so the replay is compared with the folder's code run here instead, and
    a reference of other code, other settings or missing episodes is refused."""
    from redsdf.cli import main

    folder, reference = tmp_path / "folder", tmp_path / "reference"
    run_episodes(_played_otherwise, _setup_of("old"), ["a", "b"], [0, 1, 2], folder, workers=1, progress=False)
    with pytest.raises(InputError, match="plays 2 of 4"):
        run_episodes(_played, _setup_of("new"), ["a", "b"], [0, 1, 2, 3], folder, workers=1, progress=False,
                     carry_over=2)
    run_episodes(_played, _setup_of("old"), ["a", "b"], [0, 1], reference, workers=1, progress=False)
    CALLS.clear()
    run_episodes(_played, _setup_of("new"), ["a", "b"], [0, 1, 2, 3], folder, workers=1, progress=False,
                 carry_over=CarryOver(2, str(reference)))
    assert sorted(CALLS) == sorted([("a", 0), ("a", 1), ("b", 0), ("b", 1), ("a", 3), ("b", 3)])
    adopted = json.loads((folder / CODES_FILE).read_text())["new"]
    assert adopted["replayed_alike"] == {"a": [0, 1], "b": [0, 1]}
    assert adopted["against"] == {"reference": str(reference), "machine": machine()}

    def refused(setup: str, seeds: list[int], match: str) -> None:
        other = tmp_path / f"other-{len(list(tmp_path.iterdir()))}"
        run_episodes(_played, setup, ["a", "b"], seeds, other, workers=1, progress=False)
        with pytest.raises(InputError, match=match):
            run_episodes(_played, _setup_of("newer"), ["a", "b"], [0, 1, 2, 3, 4], folder, workers=1,
                         progress=False, carry_over=CarryOver(2, str(other)))

    refused(_setup_of("elsewhere"), [0, 1], r"run by code elsewhere, not the folder's \(new, old\)")
    refused(json.dumps({**json.loads(_setup_of("old")), "factor": 4}), [0, 1], r"other settings .*\(factor differ")
    refused(_setup_of("old"), [0], "lacks episodes to compare with: a seed 1")
    assert main(["wbc", "--episodes", "1", "--reference", str(reference), "--out", str(tmp_path / "cli")]) == 2
    assert "give --carry-over N too" in capsys.readouterr().err
