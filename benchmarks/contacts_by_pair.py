"""The contacts that ended an experiment's episodes, by method: which links touched, how deep, who moved.

    python benchmarks/contacts_by_pair.py runs/wbc23 [runs/hri23 ...] [--episodes N]

Reads each run folder's episodes (whole-body or shared-workspace) and prints a markdown table per folder:
per method and pair of links (or link and the person or table), the number of episodes that ended in a contact
there, how many of those deeper than 1 mm when found, how many the 1 mm rule (the episode run on past shallower
contacts) also ended in a contact (anywhere; "-" for records from before that was kept), how many with the robot
moving towards what it touched (faster than 5 cm/s along the contact normal, ``experiments.runner.MOVING_TOWARDS``)
and the deepest.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

from redsdf.envs.bullet import CONTACT_DEPTH
from redsdf.experiments.runner import LENIENT
from redsdf.experiments.store import read_episodes


def contact_table(folder: Path, episodes_per_method: int | None = None) -> str:
    """The markdown table of the contacts in ``folder``'s episodes (see the module docstring), of the first
    ``episodes_per_method`` seeds only if given (the seeds a table was made of)."""
    rows: dict[tuple[str, str], list[dict]] = defaultdict(list)
    episodes: dict[str, int] = defaultdict(int)
    records = read_episodes(folder)
    first = min(seed for _, seed in records)
    for (method, seed), record in sorted(records.items()):
        if episodes_per_method is not None and seed >= first + episodes_per_method:
            continue
        episodes[method] += 1
        detail = record.get("collision_detail")
        if record["collision"] and detail:
            rows[(method, " - ".join(detail["links"]))].append({**detail, "lenient": record.get(LENIENT)})
    lines = [f"{folder}: {sum(episodes.values())} episodes", "",
             "| method | links | episodes | deeper than 1 mm | 1 mm rule: a contact too | robot moving towards it | "
             "deepest (mm) |", "|---|---|---:|---:|---:|---:|---:|"]
    for (method, links), found in sorted(rows.items()):
        deep = sum(d["depth_m"] > CONTACT_DEPTH for d in found)
        moving = sum(d.get("robot_moving", True) for d in found)
        deepest = 1000 * max(d["depth_m"] for d in found)
        later = [d["lenient"] for d in found]
        lenient = "-" if None in later else str(sum(d["collision"] for d in later))
        lines.append(f"| {method} (of {episodes[method]}) | {links} | {len(found)} | {deep} | {lenient} | {moving} | "
                     f"{deepest:.3f} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--episodes", type=int, help="only the first N seeds of each folder (a table's)")
    args = parser.parse_args()
    for folder in args.folders:
        print(contact_table(folder, args.episodes))


if __name__ == "__main__":
    main()
