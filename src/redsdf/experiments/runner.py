"""Episodes of every method on the same seeds, on local cores or Ray, appended to a log as they finish so that an
interrupted experiment resumes; shared by the whole-body and the shared-workspace experiments."""

from __future__ import annotations

import json
import math
import os
import sys
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterable

import numpy as np

from redsdf.errors import InputError
from redsdf.parallel import map_unordered

if TYPE_CHECKING:
    from redsdf.envs.bullet import ControlLoopConfig

CODES_FILE = "codes.json"  # other code than the set-up's that replayed the folder's episodes alike (``adopt_code``)
LOCAL = "local"  # a set-up's key for where this machine keeps what the episodes read (absolute paths): the episodes
# get it, the folder's identity leaves it out, so that a folder kept in git grows from any checkout
MOVING_TOWARDS = 0.05  # m/s: a robot point closing on what it touched faster than this moved into it; slower, or
# moving away, it was at rest: ISO/TS 15066 asks that the robot be at rest or slow when a person touches it


@dataclass(frozen=True)
class CarryOver:
    """How other code continues a folder (``adopt_code``): replay the first ``seeds`` seeds of every method it
    holds under this code and compare them with the folder's episodes, or, where those ran on another kind of CPU,
    with the same episodes run by the folder's code on this machine: the folder ``reference`` (a run of the same
    set-up from a worktree of that code)."""

    seeds: int = 0
    reference: str | None = None


def contact_record(what: str, contact, time_s: float) -> dict:
    """What a table keeps of a contact (``envs.bullet.Contact``) with ``what`` ("human", "table", "self") at
    ``time_s`` seconds: its links and depth, both sides' speeds along its normal (m/s, positive: towards the
    other) and whether the robot moved into it (``MOVING_TOWARDS``)."""
    return {"with": what, "links": [contact.link_a, contact.link_b], "depth_m": contact.depth, "time_s": time_s,
            "robot_speed_mps": round(contact.robot_speed, 4), "other_speed_mps": round(contact.other_speed, 4),
            "robot_moving": bool(contact.robot_speed > MOVING_TOWARDS)}


LENIENT = "one_mm_rule"  # a record's outcome under the earlier tables' rule: an episode runs on past contacts
# shallower than 1 mm (``envs.bullet.CONTACT_DEPTH``) to the first deeper one; the physics does not depend on the
# counting, so one run gives both rules' outcomes: the record's own fields are the strict rule's


def run_on_depth(task: ControlLoopConfig) -> float:
    """Metres: the depth of the contact that ends an episode, run on past shallower ones (``LENIENT``)."""
    from redsdf.envs.bullet import CONTACT_DEPTH

    return max(task.contact_depth, CONTACT_DEPTH)


def lenient_outcome(outcome: dict) -> dict:
    """What a record keeps under ``LENIENT`` of an episode's outcome: what the tables read, not the splits."""
    return {k: v for k, v in outcome.items() if k not in ("smoothness_terms", "final_error_per_hand_m")}


def collision_counts(records: list[dict]) -> dict[str, int | None]:
    """Episodes that ended in a contact: at any depth (the strict rule, the record's own) and under the 1 mm rule
    (``LENIENT``; None when some record predates it)."""
    lenient = [r[LENIENT] for r in records if LENIENT in r]
    return {"collisions": sum(r["collision"] for r in records),
            "collisions_deep": sum(r["collision"] for r in lenient) if len(lenient) == len(records) else None}


def lenient_mean(records: list[dict], key: str) -> tuple[float, float] | None:
    """Mean and 95 % interval of ``key`` of the records' outcomes under the 1 mm rule (None: some predate it)."""
    if not records or any(LENIENT not in r for r in records):
        return None
    return mean_ci([float(r[LENIENT][key]) for r in records])


def collision_rows() -> list[tuple[str, Callable]]:
    """The table rows of ``collision_counts``."""
    def deep(s: dict) -> str:
        return "-" if s.get("collisions_deep") is None else f"{s['collisions_deep']}/{s['episodes']}"

    return [("# collisions (any depth)", lambda s: f"{s['collisions']}/{s['episodes']}"),
            ("# collisions, 1 mm rule (run on past shallower)", deep)]


def contact_kinds(details: list[dict | None]) -> dict[str, int]:
    """Contacts with the person split by who moved: {"robot_moving": n, "robot_still": n} over contact records
    (None: no contact; records before speeds were kept count as the robot moving)."""
    human = [d for d in details if d and d["with"] == "human"]
    moving = sum(d.get("robot_moving", True) for d in human)
    return {"robot_moving": moving, "robot_still": len(human) - moving}


def run_episodes(episode: Callable, setup: str, methods, seeds: list[int], out: str | os.PathLike,
                 workers: int | None = None, ray_address: str | None = None, progress: bool = True,
                 definitions: dict[str, dict] | None = None, carry_over: int | CarryOver = 0) -> list[dict]:
    """``episode(setup, method, seed, trace)`` for every method and seed not yet in folder ``out``
    (``experiments.store``).

    ``episode`` must be a module-level function, pure in its arguments (but for timings), returning a JSON-able
    record with "method" and "seed". Each finished episode is appended at once, so an interrupted run continues
    with the episodes it had not finished, repeating and losing none. A folder holding another set-up is refused;
    one run by other code only with ``carry_over`` (seeds, or a ``CarryOver``; ``adopt_code``). The first seed's
    episodes keep their per-step trace (``trace=True``). ``definitions`` (method -> what it resolves to) are kept
    too, and a method redefined since is refused. Each new record names the code that ran it ("code", the set-up's
    source hash) and the machine's CPU ("machine", ``machine``). Where the folder holds every episode asked for,
    other code reads them without replaying any (it runs none): any checkout writes a kept folder's table; with
    ``carry_over`` it replays them first, so that the checkout's code is shown to play the folder's episodes.
    Returns all records, in (seed, method) order.
    """
    from tqdm.auto import tqdm

    from redsdf.experiments.store import EpisodeLog, read_episodes, split_single_file

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    methods = list(methods)
    carry_over = carry_over if isinstance(carry_over, CarryOver) else CarryOver(carry_over)
    wanted = [(m, s) for s in seeds for m in methods]
    done = read_episodes(out)  # of either layout: the same records after ``split_single_file`` below
    reading_only = False  # other code, every episode held: they are read, and none of this code joins them
    try:
        check_setup(out, setup)
    except CodeChanged as changed:
        if carry_over.seeds > 0:  # asked for, even with nothing to run: this code then stands for the folder's
            adopt_code(episode, setup, out, carry_over, workers, ray_address, progress)
        elif set(wanted) - set(done):
            raise InputError(f"{changed}; --carry-over N replays its first N seeds of every method under this code "
                             "and goes on if they play alike") from None
        else:
            reading_only = True
    if definitions:
        method_definitions(out, definitions)
    if reading_only:
        return _held_in_order(done, wanted, methods)
    split_single_file(out)
    pending = [(setup, m, s, s == seeds[0]) for m, s in wanted if (m, s) not in done]
    code, here = _source_hash(json.loads(setup)), machine()
    bar = tqdm(total=len(wanted), initial=len(wanted) - len(pending), desc="episodes", unit="episode",
               disable=not progress, file=sys.stderr, dynamic_ncols=True)
    with EpisodeLog(out) as log:
        for record in map_unordered(episode, pending, workers=workers or os.cpu_count() or 1,
                                    ray_address=ray_address):
            record = {**record, **({"code": code} if code else {}), "machine": here}
            log.append(record)
            done[(record["method"], record["seed"])] = record
            bar.update(1)
    bar.close()
    return _held_in_order(done, wanted, methods)


def _held_in_order(done: dict, wanted: list[tuple[str, int]], methods: list[str]) -> list[dict]:
    """The records of ``wanted`` (method, seed) in (seed, method) order."""
    return [done[key] for key in sorted(wanted, key=lambda k: (k[1], methods.index(k[0])))]


class CodeChanged(InputError):
    """A folder's episodes were run by other code than this, which has not replayed them alike."""


def check_setup(out: Path, setup: str) -> None:
    """Keep the set-up (a JSON string) in out/setup.json; InputError naming what differs if the folder holds
    another one, so that episodes of different settings, models or code never mix in one table. Other code alone
    is ``CodeChanged``, and is accepted once it has replayed the folder's episodes alike (out/codes.json). The
    set-up's ``LOCAL`` paths are neither kept nor compared."""
    from redsdf.atomic import write_text

    path = out / "setup.json"
    wanted = json.loads(setup)
    wanted.pop(LOCAL, None)
    if not path.exists():
        write_text(path, json.dumps(wanted, indent=1))
        return
    held = json.loads(path.read_text())
    if held == wanted:
        return
    differ = sorted(k for k in set(held) | set(wanted) if held.get(k) != wanted.get(k))
    if _without_code(held) != _without_code(wanted):
        raise InputError(f"{out} holds episodes of another set-up ({', '.join(differ)} differ; see {path}); "
                         "use a new --out")
    mine = _source_hash(wanted)
    if mine not in _adopted(out):
        raise CodeChanged(f"{out} holds episodes of other code (source {_source_hash(held)}, this is {mine}; see "
                          f"{path})")


def machine() -> str:
    """This machine's CPU as /proc/cpuinfo names it (else the platform's), which each new record keeps: the same
    code plays a seed's episode alike on one kind of CPU, not across kinds (float rounding, amplified by the
    contact-rich pushes)."""
    import platform

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def adopt_code(episode: Callable, setup: str, out: Path, carry_over: int | CarryOver, workers: int | None = None,
               ray_address: str | None = None, progress: bool = True) -> None:
    """Let this code (``setup``'s source hash) continue a folder run by other code: replay the first
    ``carry_over.seeds`` seeds of every method the folder holds and compare what each episode did (not its
    timings, ``episode_differences``) with the folder's records, or with those of ``carry_over.reference``
    (``check_reference``). All alike, the code is kept in out/codes.json with the episodes it replayed; otherwise
    InputError naming those that differ, and the folder is left as it was."""
    from tqdm.auto import tqdm

    from redsdf.atomic import write_text
    from redsdf.experiments.store import read_episodes

    carry_over = carry_over if isinstance(carry_over, CarryOver) else CarryOver(carry_over)
    held = read_episodes(out)
    if not held:
        raise InputError(f"{out} holds no episodes to replay under this code; use a new --out")
    first = min(seed for _, seed in held)  # the seed whose episodes were traced
    replayed: dict[str, list[int]] = {}
    for method, seed in sorted(held, key=lambda k: (k[1], k[0])):
        if len(replayed.setdefault(method, [])) < carry_over.seeds:
            replayed[method].append(seed)
    if carry_over.reference:
        held = check_reference(out, Path(carry_over.reference), replayed)
    tasks = [(setup, m, s, s == first) for m, seeds in replayed.items() for s in seeds]
    differing = []
    bar = tqdm(total=len(tasks), desc="replaying", unit="episode", disable=not progress, file=sys.stderr,
               dynamic_ncols=True)
    for record in map_unordered(episode, tasks, workers=workers or os.cpu_count() or 1, ray_address=ray_address):
        key = (record["method"], record["seed"])
        fields = episode_differences(held[key], record)
        if fields:
            differing.append(f"{key[0]} seed {key[1]}: {', '.join(fields)}")
        bar.update(1)
    bar.close()
    if differing:
        ran_on = sorted({held[(m, s)].get("machine", "a machine not recorded") for _, m, s, _ in tasks} - {machine()})
        elsewhere = (f"; the held episodes ran on {', '.join(ran_on)}, this is {machine()}: an episode replays alike "
                     f"only on the kind of CPU that ran it" if ran_on else "")
        compared = f"{out}" + (f" (against {carry_over.reference})" if carry_over.reference else "")
        raise InputError(f"this code plays {len(differing)} of {len(tasks)} replayed episodes of {compared} "
                         f"otherwise ({'; '.join(sorted(differing)[:3])}){elsewhere}; use a new --out")
    wanted = json.loads(setup)
    against = {"against": {"reference": str(carry_over.reference), "machine": machine()}} if carry_over.reference \
        else {}
    adopted = {**_adopted(out), _source_hash(wanted): {"version": wanted["identity"]["code"]["version"],
                                                       "replayed_alike": replayed, **against}}
    write_text(out / CODES_FILE, json.dumps(adopted, indent=1, sort_keys=True))


COMPARED = ("steps", "collision", "collision_detail", "success", "targets_reached", "smoothness", "smoothness_terms")


def episode_differences(a: dict, b: dict) -> list[str]:
    """The fields of ``COMPARED`` (what an episode did, not its timings) in which two records of one episode
    differ, numbers to 1e-9 relative."""
    def same(x, y) -> bool:
        if isinstance(x, dict) and isinstance(y, dict):
            return x.keys() == y.keys() and all(same(x[k], y[k]) for k in x)
        if isinstance(x, float) or isinstance(y, float):
            return isinstance(x, (int, float)) and isinstance(y, (int, float)) and math.isclose(x, y, rel_tol=1e-9)
        return x == y

    return [name for name in COMPARED if not same(a.get(name), b.get(name))]


def check_reference(out: Path, reference: Path, replayed: dict[str, list[int]]) -> dict[tuple[str, int], dict]:
    """The records of ``reference`` to compare a replay with in place of folder ``out``'s: InputError unless it was
    run by ``out``'s code (or one it adopted) with ``out``'s settings, and holds every episode of ``replayed``.
    Where each kept its clips and the hash of each model's files may differ (the models by name), as may
    ``LOCAL``: a reference is run from a worktree of older code, whose files record those otherwise."""
    from redsdf.experiments.store import read_episodes

    if not (reference / "setup.json").exists():
        raise InputError(f"the reference {reference} holds no set-up: run the folder's code there first")
    held, theirs = (json.loads((folder / "setup.json").read_text()) for folder in (out, reference))
    codes = {_source_hash(held), *_adopted(out)}
    if _source_hash(theirs) not in codes:
        raise InputError(f"the reference {reference} was run by code {_source_hash(theirs)}, not the folder's "
                         f"({', '.join(sorted(c for c in codes if c))})")
    mine, other = _settings(held), _settings(theirs)
    if mine != other:
        differ = sorted(k for k in mine.keys() | other.keys() if mine.get(k) != other.get(k))
        raise InputError(f"the reference {reference} ran other settings than {out} ({', '.join(differ)} differ)")
    records = read_episodes(reference)
    missing = [f"{m} seed {s}" for m, seeds in replayed.items() for s in seeds if (m, s) not in records]
    if missing:
        raise InputError(f"the reference {reference} lacks episodes to compare with: {', '.join(missing[:3])}")
    return records


def _settings(setup: dict) -> dict:
    """A set-up less what a reference of older code may record otherwise: the code, its models' file hashes (by
    name only), where generated clips are kept (by their folder's name) and ``LOCAL``."""
    kept = {k: v for k, v in setup.items() if k not in ("identity", LOCAL)}
    kept["models"] = {role: m.get("name") for role, m in setup.get("identity", {}).get("models", {}).items()}
    if isinstance(kept.get("clips"), dict) and "generated" in kept["clips"]:
        kept["clips"] = {**kept["clips"], "generated": Path(kept["clips"]["generated"]).name}
    return kept


def _source_hash(setup: dict) -> str | None:
    return setup.get("identity", {}).get("code", {}).get("source_sha256")


def _without_code(setup: dict) -> dict:
    identity = {k: v for k, v in setup.get("identity", {}).items() if k != "code"}
    return {**setup, "identity": identity}


def _adopted(out: Path) -> dict[str, dict]:
    path = out / CODES_FILE
    return json.loads(path.read_text()) if path.exists() else {}


def exempt_pairs(env_type: type, task: ControlLoopConfig) -> list[list[str]]:
    """The link pairs whose contacts a task's simulation (``env_type(task)``, its robot a ``BulletRobot``) does
    not count: one joint apart, rigidly joined or touching at the task's start; sorted, as a run's set-up lists
    them. Made once per task settings and process."""
    return _exempt_pairs(env_type, type(task), json.dumps(asdict(task), sort_keys=True))


@lru_cache(maxsize=8)
def _exempt_pairs(env_type: type, task_type: type, task: str) -> list[list[str]]:
    env = env_type(task_type(**json.loads(task)))
    try:
        return _listed(env)
    finally:
        env.close()


def _listed(env) -> list[list[str]]:
    return sorted(map(list, env.robot.exempt))


def check_exempt_pairs(env, listed: list[list[str]]) -> None:
    """RuntimeError if ``env``'s simulation exempts other link pairs than a run's set-up lists (``exempt_pairs``)."""
    if _listed(env) != listed:
        raise RuntimeError("this simulation exempts other link pairs than the run's set-up lists")


def identity(models: dict[str, str]) -> dict:
    """What an experiment's episodes depend on beyond its settings: the code (a hash of the package's source,
    ``code_lines`` of each module, and its version) and each named model's weights (``models``: role -> a shipped
    name or folder; "" for none)."""
    import hashlib

    import redsdf
    from redsdf.model.checkpoint import resolve

    source = Path(redsdf.__file__).parent
    code = hashlib.sha256()
    for path in sorted(source.rglob("*.py")):
        code.update(str(path.relative_to(source)).encode() + b"\0" + code_lines(path.read_text()).encode())
    weights = {}
    for role, name in sorted(models.items()):
        files = sorted(resolve(name).glob("model.*")) if name else []
        weights[role] = {"name": name, "sha256": hashlib.sha256(b"".join(f.read_bytes() for f in files)).hexdigest()
                         [:16] if files else None}
    return {"code": {"version": redsdf.__version__, "source_sha256": code.hexdigest()[:16]}, "models": weights}


def code_lines(source: str) -> str:
    """A module's source without its docstrings, comment lines and blank lines: what ``identity`` hashes, so that
    an edit of the documentation alone leaves a folder's code as it was. Read from the text (the syntax tree only
    places the docstrings), so the same source gives the same lines under any Python."""
    import ast

    lines = source.splitlines()
    dropped: set[int] = set()
    for node in ast.walk(ast.parse(source)):
        body = getattr(node, "body", None)
        if not isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) or not body:
            continue
        first = body[0]
        if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
            span = range(first.lineno - 1, first.end_lineno)
            # the offsets count UTF-8 bytes
            whole_lines = not lines[span[0]].encode()[:first.col_offset].strip() and \
                not lines[span[-1]].encode()[first.end_col_offset:].strip()
            if whole_lines:  # a docstring sharing a line with code stays, and the code with it
                dropped.update(span)
    return "\n".join(line.rstrip() for i, line in enumerate(lines)
                     if i not in dropped and line.strip() and not line.lstrip().startswith("#"))


def method_definitions(out: Path, definitions: dict[str, dict]) -> None:
    """Keep each method's resolved definition (its distance model and repulsion) in out/methods.json; InputError
    if a method already run there is now defined otherwise (a preset changed), so its episodes would mix."""
    from redsdf.atomic import write_text

    path = out / "methods.json"
    held = json.loads(path.read_text()) if path.exists() else {}
    changed = sorted(m for m in definitions if m in held and held[m] != definitions[m])
    if changed:
        raise InputError(f"{out} holds episodes of {', '.join(changed)} defined otherwise (see {path}); "
                         "use a new --out")
    write_text(path, json.dumps({**held, **definitions}, indent=1, sort_keys=True))


def tuning_records(out: str | os.PathLike, methods: Iterable[str], first_seed: int, episodes: int) -> list[dict]:
    """The stored episodes of a tuning folder ``out`` for ``methods`` on seeds ``first_seed`` to ``first_seed +
    episodes - 1``, whatever code ran them (a tuning script's ``--picks-only``); ValueError if it holds none."""
    from redsdf.experiments.store import read_episodes

    wanted, held = set(methods), read_episodes(out).values()
    records = [r for r in held if r["method"] in wanted and first_seed <= r["seed"] < first_seed + episodes]
    if not records:
        raise ValueError(f"{out} holds no tuning episodes")
    return records


def episodes_of(name: str, held: list[dict[tuple[str, int], dict]]) -> dict[int, dict]:
    """Seed -> record of method ``name`` among several run folders' records (``store.read_episodes`` each, in order):
    METHOD from the first folder holding it, METHOD@K from the K-th (counted from 1); {} where none does."""
    method, _, index = name.rpartition("@")
    if method and index.isdigit() and 1 <= int(index) <= len(held):
        sources = [held[int(index) - 1]]
    else:
        method, sources = name, held
    for records in sources:
        found = {seed: r for (m, seed), r in records.items() if m == method}
        if found:
            return found
    return {}


def mean_ci(values) -> tuple[float, float]:
    """Mean and half-width of its 95 % confidence interval (normal approximation); nan for no values, and a nan
    half-width for one (one sample bounds nothing)."""
    values = np.asarray(values, dtype=float)
    if len(values) == 0:
        return float("nan"), float("nan")
    half = 1.96 * values.std(ddof=1) / np.sqrt(len(values)) if len(values) > 1 else float("nan")
    return float(values.mean()), float(half)


def paired(records: dict[tuple[str, int], dict], a: str, b: str, seeds: set[int] | None = None,
           same_reach: bool = False) -> dict:
    """The comparison of methods a and b (names in ``records``, (method, seed) -> record) on the seeds both ran
    (within ``seeds`` if given): "seeds", "collisions" and "reached" per method, and on the seeds neither
    touched anything "free" (their count), "smoothness" per method (mean, half-width), "ratio" (B over A, of
    the means) and "median_ratio" (of the per-seed ratios). A table's smoothness averages each method over its own
    contact-free episodes; this one judges both on the same seeds. ``same_reach`` keeps for the smoothness only
    the seeds where both also reached as many targets (or both succeeded or failed): each target reached is a
    turn of the command that the smoothness counts, so a method reaching more is charged for it."""

    ran = {method: {s for m, s in records if m == method} for method in (a, b)}
    both = sorted(ran[a] & ran[b] & (ran[a] if seeds is None else seeds))
    if not both:
        raise InputError(f"no seed that both {a} and {b} ran")
    row = {"seeds": len(both), "collisions": {}, "reached": {}, "smoothness": {}}
    for method in (a, b):
        runs = [records[(method, s)] for s in both]
        row["collisions"][method] = sum(r["collision"] for r in runs)
        row["reached"][method] = mean_ci([_reached(r) for r in runs])
    free = [s for s in both if not records[(a, s)]["collision"] and not records[(b, s)]["collision"]]
    if same_reach:
        free = [s for s in free if _reached(records[(a, s)]) == _reached(records[(b, s)])]
    row["free"] = len(free)
    smooth = {m: np.array([records[(m, s)]["smoothness"] for s in free]) for m in (a, b)}
    row["smoothness"] = {m: mean_ci(v) for m, v in smooth.items()}
    row["ratio"] = float(smooth[b].mean() / smooth[a].mean()) if free else float("nan")
    row["median_ratio"] = float(np.median(smooth[b] / smooth[a])) if free else float("nan")
    return row


def _reached(record: dict) -> float:
    """An episode's targets reached (shared workspace) or its success as 0 / 1 (whole body)."""
    return float(record["targets_reached"]) if "targets_reached" in record else float(record["success"])


def step_times(distance_ms: list[float], step_ms: list[float]) -> dict:
    """An episode's times per control step, ms, of the distance queries and of the whole step: the median, the
    mean (the paper reports means) and the 95th percentile of each."""
    times = {}
    for name, values in (("distance_ms", distance_ms), ("step_ms", step_ms)):
        times.update({name: float(np.median(values)), f"{name}_mean": float(np.mean(values)),
                      f"{name}_p95": float(np.percentile(values, 95))})
    return times


def control_metrics(records: list[dict]) -> dict:
    """What every experiment reports of its episodes (one method's records): smoothness over the collision-free
    ones (mean, 95 % interval); for the distance queries and the whole control step, the median (of the episodes'
    medians), the mean (95 % interval over the episodes' means) and the 95th percentile (the median of the
    episodes'); and fail-safe stops, in steps and in episodes with any."""
    metrics = {"smoothness": mean_ci([r["smoothness"] for r in records if not r["collision"]]),
               "faults": int(sum(r["faults"] for r in records)),
               "fault_episodes": int(sum(r["faults"] > 0 for r in records))}
    for name in ("distance_ms", "step_ms"):
        kept = [r for r in records if f"{name}_mean" in r]  # episodes run before these were kept have none
        metrics.update({name: float(np.median([r[name] for r in records])),
                        f"{name}_mean": mean_ci([r[f"{name}_mean"] for r in kept]) if kept else None,
                        f"{name}_p95": float(np.median([r[f"{name}_p95"] for r in kept])) if kept else None})
    return metrics


def plus_minus(value: tuple[float, float], digits: int = 2) -> str:
    """A (mean, half-width) pair as "mean ± half-width"; "-" for no values, the mean alone for one (``mean_ci``'s
    nans)."""
    if np.isnan(value[0]):
        return "-"
    if np.isnan(value[1]):
        return f"{value[0]:.{digits}f}"
    return f"{value[0]:.{digits}f} ± {value[1]:.{digits}f}"


def control_rows(threads: int) -> list[tuple[str, Callable]]:
    """The table rows of ``control_metrics``: smoothness, times (median; mean ± 95 % interval / p95) and
    fail-safe stops."""

    def times(name: str) -> Callable:
        return lambda s: "-" if s.get(f"{name}_mean") is None else \
            f"{s[name]:.2f}; {plus_minus(s[f'{name}_mean'])} / {s[f'{name}_p95']:.2f}"

    return [("Smoothness", lambda s: plus_minus(s["smoothness"])),
            (f"Distance time (ms, {threads} thread): median; mean / p95", times("distance_ms")),
            (f"Control step (ms, {threads} thread): median; mean / p95", times("step_ms")),
            ("Fail-safe stops (steps; episodes)", lambda s: f"{s['faults']}; {s.get('fault_episodes', '-')}")]


def markdown_table(summary: dict[str, dict], rows: list[tuple[str, Callable]]) -> str:
    """Methods as columns, one row per (name, cell of a method's summary), as the paper's Table I."""
    methods = list(summary)
    lines = ["| | " + " | ".join(methods) + " |", "|---" * (len(methods) + 1) + "|"]
    lines += [f"| {name} | " + " | ".join(cell(summary[m]) for m in methods) + " |" for name, cell in rows]
    return "\n".join(lines) + "\n"


def choose_presets(summary: dict[str, dict], score: str = "success_rate", holding_speed: float = 0.0,
                   collisions_of: Callable[[dict], float] | None = None) -> dict[str, dict[str, str]]:
    """From tuning runs of ``distance:kappa:v_bar`` methods, per distance model: ``task``, the setting with the
    highest ``score`` (a summary key; fewer collisions break ties), and ``cautious``, among the settings that
    repel at least as strongly (kappa and v_bar both at least the task's, one of them more), the best scoring of
    those with the fewest collisions. Only settings whose push at contact, v_bar, is at least ``holding_speed`` m/s
    are chosen: a weaker push cannot hold off a point that the attraction drives at that speed (whole-body
    tuning passes the PID's cap); ValueError if a distance model has none. ``collisions_of(row)`` counts a
    setting's collisions (default: all of them, ``row["collisions"]``); the shared workspace's tuning may count
    only those with the obstacle the setting pushes from, the person."""
    collisions = collisions_of or (lambda row: row["collisions"])

    def value(s: dict) -> float:
        v = s[score]
        return v[0] if isinstance(v, (tuple, list)) else v

    chosen: dict[str, dict[str, str]] = {}
    for distance in dict.fromkeys(m.split(":")[0] for m in summary if ":" in m):
        mine = {m: s for m, s in summary.items() if m.split(":")[0] == distance
                and float(m.split(":")[2]) >= holding_speed}
        if not mine:
            raise ValueError(f"no {distance} setting pushes at {holding_speed} m/s or more at contact")
        task = max(mine, key=lambda m: (value(mine[m]), -collisions(mine[m])))
        strength = {m: tuple(float(v) for v in m.split(":")[1:]) for m in mine}
        stronger = [m for m in mine if m != task and all(a >= b for a, b in zip(strength[m], strength[task]))]
        stronger = stronger or [task]
        fewest = min(collisions(mine[m]) for m in stronger)
        cautious = max((m for m in stronger if collisions(mine[m]) == fewest), key=lambda m: value(mine[m]))
        chosen[distance] = {"task": task, "cautious": cautious}
    return chosen
