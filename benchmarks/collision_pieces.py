"""How closely the simulation's collision shapes follow the link meshes: per link, how far its convex pieces
(``envs.bullet.convex_pieces``, what pybullet collides) and its single convex hull reach outside the mesh.

    python benchmarks/collision_pieces.py [--body tiago] [--body human] [--out runs/collision_pieces.md]

Every distance model of the project is built from the same meshes, so a piece standing out of its mesh by e mm is
a contact the simulation reports e mm before the meshes touch. Prints (and writes, with --out) a markdown table:
faces, the hull's largest excess, the pieces, their largest and 99th-percentile excess (2000 surface samples per
piece), the seconds the split took (per closed part: its hull or CoACD's pieces, ``envs.bullet.PIECES``; "cached"
where the simulation had made them). Mirror-image links (TIAGo++'s left arm and hand) are left out: their meshes
are the right side's.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from redsdf.atomic import write_text
from redsdf.envs.bullet import PIECES, convex_pieces, pieces_file, read_pieces, surface_excess
from redsdf.geometry.articulated import load_articulated, load_human

HEADER = ["| body | link | faces | hull: max excess (mm) | pieces | max excess (mm) | p99 excess (mm) | split (s) |",
          "|---|---|---:|---:|---:|---:|---:|---:|"]


def piece_rows(body) -> list[str]:
    """The table rows of one body's links, from the pieces the simulation caches (made here if missing)."""
    rows = []
    for name, link in zip(body.link_names, body.links):
        if "left" in name and any(part in name for part in ("arm", "hand", "wrist")):
            continue
        file = pieces_file(body, name)
        start = time.perf_counter()
        made = not file.is_file()
        pieces = convex_pieces(link.parts) if made else read_pieces(file)
        seconds = f"{time.perf_counter() - start:.1f}" if made else "cached"
        excess = surface_excess(link.parts, pieces)
        hull = surface_excess(link.parts, [link.as_mesh().convex_hull]).max()
        rows.append(f"| {body.name} | {name} | {sum(len(p.faces) for p in link.parts)} | {1000 * hull:.1f} | "
                    f"{len(pieces)} | {1000 * excess.max():.1f} | {1000 * np.quantile(excess, 0.99):.1f} | {seconds} |")
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--body", action="append", choices=("tiago", "human"), help="default: both")
    parser.add_argument("--out", type=Path, help="also write the table here (markdown)")
    args = parser.parse_args()
    print(f"CoACD settings: {PIECES}")
    print("\n".join(HEADER))
    rows = []
    for name in args.body or ("tiago", "human"):
        rows += piece_rows(load_human() if name == "human" else load_articulated("tiago"))
    if args.out:
        write_text(args.out, "\n".join([f"CoACD settings: {PIECES}", "", *HEADER, *rows]) + "\n")


if __name__ == "__main__":
    main()
