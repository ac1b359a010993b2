"""How the shipped articulated models were made: data, training on a time budget, held-out evaluation.

    python benchmarks/make_shipped_models.py data tiago-self OUT --configs 800 --points 6000
    python benchmarks/make_shipped_models.py train tiago-self OUT --minutes 80
    python benchmarks/make_shipped_models.py data human OUT --range-fraction 0.4 --configs 2000 --points 3000
    python benchmarks/make_shipped_models.py train human OUT --range-fraction 0.4 --minutes 45
    # the human over motion poses (issue 12): clips, data from their frames, evaluation on held-out clips
    redsdf clips --count 60 --seed 1000000 --out OUT/clips && redsdf clips --count 20 --seed 2000000 --out HELD_OUT
    redsdf data human --clips OUT/clips --configs 2000 --points 3000 --out OUT/data
    python benchmarks/make_shipped_models.py train human OUT --from-data --minutes 30 --held-out-clips HELD_OUT
    python benchmarks/make_shipped_models.py links human OUT_LINKS --from-data OUT --links human-urdf-links \
        --held-out-clips HELD_OUT     # the per-link human's groups, asked within the clips' range (retired)
    # the one shipped per-link human, human-links: human-urdf-links' groups with the URDF's limits, evaluated on
    # 200 poses drawn within them (a per-link field answers there whatever limits its checkpoint records)
    python benchmarks/make_shipped_models.py links human src/redsdf/pretrained/human-links --links human-urdf-links
    # per-link checkpoints made before the pruning bounds were kept: the same networks, re-saved with them
    python benchmarks/make_shipped_models.py bounds human src/redsdf/pretrained/human-urdf-links
    # then a second run of each from the first one's weights, data in OUT2/data (a link to OUT/data):
    python benchmarks/make_shipped_models.py train tiago-self OUT2 --init OUT --lr 3e-4 --minutes 30
    python benchmarks/make_shipped_models.py train human OUT2 --range-fraction 0.4 --init OUT --lr 3e-4 --minutes 30

The same as `redsdf data urdf` + `redsdf train` + `redsdf eval --configs 200`, with the settings written here:
a 256-wide network (5 layers), 500 steps of 4096 rows per epoch, no early stopping, one torch thread, epochs
planned to fit the minutes on this machine; then 200 held-out configurations (seed [0, 1000003], never a
training seed) evaluated against exact ground truth, the report kept in OUT (eval.json, eval.md, model.json).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from redsdf.data.dataset import Dataset
from redsdf.evaluation.evaluate import EvalConfig, evaluate_configurations
from redsdf.fitting.fit import record_evaluation, timed
from redsdf.data.generate import ArticulatedDataConfig, build_articulated, human_data_config
from redsdf.geometry.articulated import load_articulated, sample_configurations
from redsdf.model.redsdf import ReDSDFConfig
from redsdf.training.train import TrainConfig, train


def shipped_train_config(lr: float = 1e-3, init: str | None = None) -> TrainConfig:
    """The shipped single networks' settings (module docstring); the epochs are planned to the minutes."""
    return TrainConfig(steps_per_epoch=500, batch_size=4096, val_rows=50_000, patience=10**6, threads=1,
                       model=ReDSDFConfig(hidden=256), lr=lr, init=init)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("stage", choices=("data", "train", "links", "bounds"))
    parser.add_argument("body", help="preset: tiago-self or human")
    parser.add_argument("out", type=Path)
    parser.add_argument("--configs", type=int, default=800)
    parser.add_argument("--points", type=int, default=6000, help="surface points per configuration")
    parser.add_argument("--range-fraction", type=float, default=1.0)
    parser.add_argument("--minutes", type=float, default=60.0, help="training budget")
    parser.add_argument("--init", help="start from this model's weights (a second, fine-tuning run)")
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--from-data", nargs="?", const="", metavar="RUN", help="the body as RUN/data (default "
                        "OUT/data) records it (the joint limits of motion clips), not the preset")
    parser.add_argument("--links", help="links: the per-link model whose groups are asked within the new limits")
    parser.add_argument("--held-out-clips", type=Path, help="train: evaluate on 200 poses of these clips instead")
    args = parser.parse_args()
    if args.stage == "bounds":  # a per-link checkpoint in OUT re-saved with its networks' pruning bounds
        import redsdf
        from redsdf.evaluation.evaluate import body_for
        from redsdf.fitting.links import with_bounds

        model = redsdf.load(str(args.out))
        with_bounds(model, body_for(model)).save(args.out)
        return
    if args.from_data is not None:
        from redsdf.geometry.articulated import body_from_spec

        body = body_from_spec(Dataset(Path(args.from_data or args.out) / "data").body["spec"])
    else:
        body = load_articulated(args.body, range_fraction=args.range_fraction)
    if args.stage == "data":
        make = human_data_config if args.body == "human" else ArticulatedDataConfig
        start = time.time()
        build_articulated(body, args.out / "data", make(configs=args.configs, surface_points=args.points), workers=2)
        (args.out / "data" / "generation_seconds.txt").write_text(f"{time.time() - start:.1f}\n")
        return
    if args.stage == "links":
        import redsdf

        model = redsdf.load(args.links).with_limits(body.limits)
        model.metadata["body"] = body.describe()
        limits = (f"the body in {args.from_data or args.out}/data" if args.from_data is not None
                  else f"the preset '{args.body}' (range fraction {args.range_fraction:g})")
        model.metadata["made_by"] = f"the groups of {args.links} (unchanged), joint limits of {limits}"
        model.save(args.out)
        model = redsdf.load(str(args.out))
    else:
        dataset = Dataset(args.out / "data")
        config = shipped_train_config(lr=args.lr, init=args.init)
        model = train(dataset, args.out, timed(config, dataset, args.minutes, args.out))
    if args.held_out_clips:
        from redsdf.motion import clip_poses, read_clips

        held_out = clip_poses([c for _, c in read_clips(args.held_out_clips)], 200, seed=1)
    else:
        held_out, _ = sample_configurations(body, 200, seed=[0, 1_000_003])
    report = evaluate_configurations(model, body, held_out, EvalConfig(chamfer_resolution=0), progress=True)
    record_evaluation(model, args.out, report)
    print(json.dumps({k: report[k] for k in ("near", "mid", "far", "configurations")}, indent=1))


if __name__ == "__main__":
    main()
