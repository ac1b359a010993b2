"""Methods compared seed by seed: one method against another on the seeds both ran, smoothness on the seeds both
finished without a contact.

    python benchmarks/paired.py runs/hri26 [runs/hri28 ...] --pairs redsdf-task:redsdf-task+implicit [--episodes N]

A table's smoothness is the mean over each method's own contact-free episodes, and methods that touch in
different episodes are then averaged over different sets of seeds: a method that finishes the hard seeds is
charged their avoidance, one that collides there is not. Here each pair is judged on the same seeds: for every
pair A:B of ``--pairs``, the seeds both ran (the first N of the folder with ``--episodes``), each method's
contacts (any depth) and targets reached (shared workspace) or success (whole body), and the smoothness of both
on the seeds where neither touched anything: mean ± the half-width of a 95 % interval, the ratio of the means
B / A and the median of the per-seed ratios. Several folders are read as one: runs of the same experiment (the
same seeds and clips) at different commits or settings; a method comes from the first folder that holds it, or
from the K-th (counted from 1) as METHOD@K (``perlink-task@1:perlink-task@2``). ``--same-reach`` compares the
smoothness only on the seeds where both also reached as many targets (each target reached turns the command).
Each folder's code version is printed; whether a method's episodes reproduce across versions is for the caller
to have checked (``benchmarks/same_episodes.py``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from redsdf.experiments.runner import episodes_of, paired, plus_minus
from redsdf.experiments.store import holds_episodes, read_episodes


def paired_table(folders: list[Path], pairs: list[str | tuple[str, str]], episodes: int | None = None,
                 same_reach: bool = False) -> str:
    """The markdown table of ``pairs`` ("A:B" or (A, B)) in the episodes of ``folders`` (see the module
    docstring)."""
    held = [read_episodes(folder) for folder in folders]
    known = {method.partition("@")[0] for records in held for method, _ in records}
    pairs = [split_pair(p, known) if isinstance(p, str) else p for p in pairs]
    records = {}
    for name in {m for pair in pairs for m in pair}:
        found = episodes_of(name, held)
        if not found:
            raise SystemExit(f"no episodes of {name} in {', '.join(map(str, folders))}")
        records.update({(name, seed): r for seed, r in found.items()})
    first = min(s for _, s in records)
    seeds = None if episodes is None else set(range(first, first + episodes))
    kind = "targets" if any("targets_reached" in r for r in records.values()) else "success"
    free = "seeds neither touched, as many reached" if same_reach else "seeds neither touched"
    lines = [f"| A | B | seeds | # collisions A / B | {kind} A / B | {free} | smoothness A | "
             "smoothness B | B / A (means) | B / A (median per seed) |", "|---|---|---:|---|---|---:|---|---|---:|---:|"]
    for a, b in pairs:
        r = paired(records, a, b, seeds, same_reach)
        lines.append(f"| {a} | {b} | {r['seeds']} | {r['collisions'][a]} / {r['collisions'][b]} | "
                     f"{plus_minus(r['reached'][a])} / {plus_minus(r['reached'][b])} | {r['free']} | "
                     f"{plus_minus(r['smoothness'][a])} | {plus_minus(r['smoothness'][b])} | {r['ratio']:.2f} | "
                     f"{r['median_ratio']:.2f} |")
    return "\n".join(lines)


def code_version(folder: Path) -> str:
    """The code a run folder's episodes came from, as its set-up names it."""
    code = json.loads((folder / "setup.json").read_text())["identity"]["code"]
    return f"{folder}: redsdf {code['version']}, source {code['source_sha256']}"


def split_pair(text: str, known: set[str]) -> tuple[str, str]:
    """"A:B" as (A, B), at the colon where both sides are methods the folders hold (names such as
    ``hands:0.15:3.0`` hold colons themselves); ``METHOD@K`` picks the K-th folder. SystemExit if none is."""
    colons = [i for i, c in enumerate(text) if c == ":"]
    for i in colons:
        a, b = text[:i], text[i + 1:]
        if a.partition("@")[0] in known and b.partition("@")[0] in known:
            return a, b
    if len(colons) == 1 and all(text.split(":")):
        return tuple(text.split(":"))  # one split only: let the table name the method it lacks
    raise SystemExit(f"'{text}' is not A:B of two methods the folders hold ({', '.join(sorted(known))})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", type=Path, nargs="+")
    parser.add_argument("--pairs", nargs="+", required=True, help="A:B, two method names")
    parser.add_argument("--episodes", type=int)
    parser.add_argument("--same-reach", action="store_true", help="smoothness only where both reached as many")
    args = parser.parse_args()
    for folder in args.folders:
        if not holds_episodes(folder):
            raise SystemExit(f"{folder} holds no episodes")
        print(code_version(folder))
    print(paired_table(args.folders, args.pairs, args.episodes, args.same_reach))


if __name__ == "__main__":
    main()
