"""New objects without retraining: a model trained on some of LM-O's models, exported for all.

    python benchmarks/transfer.py --seen 1 5 6 8 [--full real-bench] [--out transfer-bench] \
        [--others catalogue-bench/catalogue-22] [--data ../shared/data/real/lmo-dev] \
        [--steps 700] [--visib 0.5] [--every 2]

Trains the default network --steps steps on the --seen models only (their renders taken from
the cache of `benchmarks/real.py --out FULL`, linked, not rendered again), exports the
repository of every model of that cache with it (what `rgb2cad export` of objects the model
never saw does) and evaluates the data set's instances, with their annotated boxes, at least
--visib visible, every --every-th photo. Prints the paper's table for the seen and the unseen
objects apart; FULL's own model (trained on all) beside it gives the same objects trained
on. With --others (a catalogue folder of `benchmarks/catalogue.py`: its models/ and cache/),
its models that are not the data set's join the seen ones in training (their renders linked
from its cache), and the objects trained on are scored with its model of the same steps
(run-STEPS: all of the data set's models and the others). No photo's pose, box or mask
reaches training.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from catalogue import evaluated, link, rendered, trained
from real import SHARED

from rgb2cad.model.train import TrainConfig
from rgb2cad.pipeline.datasets import load_bop, select_instances
from rgb2cad.pipeline.evaluate import markdown_table, tables


def seen_cache(full: Path, models: Path, seen: list[str], out: Path, rgbd_views: int,
               others: Path | None = None) -> Path:
    """A render cache of the seen models (and of the others catalogue's models that are not
    in `models`): their CAD files linked into out/models, the full (and others) caches'
    shards linked into out/cache, which rendering then finds done."""
    (out / "models").mkdir(parents=True, exist_ok=True)
    sources = [models / f"{oid}.ply" for oid in seen]
    if others is not None:
        sources += [p for p in sorted((others / "models").iterdir())
                    if not (models / p.name).exists()]
    for source in sources:
        link(source, out / "models" / source.name)
    rendered(out / "models", out / "cache", [full, others], rgbd_views, progress=False)
    return out / "cache"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seen", nargs="+", type=int, required=True, help="BOP object ids")
    parser.add_argument("--data", type=Path, default=SHARED)
    parser.add_argument("--full", type=Path, default=Path("real-bench"),
                        help="the out folder of benchmarks/real.py (its cache and model)")
    parser.add_argument("--out", type=Path, default=Path("transfer-bench"))
    parser.add_argument("--others", type=Path, default=None,
                        help="a catalogue folder of benchmarks/catalogue.py whose other "
                             "models join the seen ones in training")
    parser.add_argument("--steps", type=int, default=700)
    parser.add_argument("--rgbd-views", type=int, default=40)
    parser.add_argument("--visib", type=float, default=0.5)
    parser.add_argument("--every", type=int, default=2)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    seen = [f"obj_{oid:06d}" for oid in args.seen]
    out = args.out / ("_".join(str(oid) for oid in args.seen) + ("+others" if args.others else ""))
    cache = seen_cache(args.full, args.data / "models", seen, out, args.rgbd_views, args.others)
    seconds = trained(cache, out / "run", TrainConfig(steps=args.steps))
    trained_on = sorted(p.stem for p in (out / "models").iterdir())
    print(f"trained on {len(trained_on)} models ({', '.join(trained_on)}): {seconds:.0f} s",
          flush=True)
    instances, _ = load_bop(args.data)
    chosen = select_instances(instances, args.visib, args.every)
    summary = {}
    full_run, full_repo = args.full / "run", args.full / "repository.h5"
    if args.others is not None:
        full_run, full_repo = (args.others / f"run-{args.steps}",
                               args.others / f"repository-{args.steps}.h5")
    for name, run, repo in (("model of the seen", out / "run", out / "repository.h5"),
                            ("model of all", full_run, full_repo)):
        # The repository of every model of FULL's cache: objects the model never saw too.
        rows = evaluated(args.full / "cache", run, repo, chosen, args.workers)
        for label, keep in (("seen", True), ("unseen", False)):
            group = [r for r in rows if (r.instance.object_id in seen) == keep]
            summary[f"{name}, {label} objects"] = tables({"ours": group})["ours"]
    print(f"\nvisib_fract >= {args.visib}, every {args.every}. photo: {len(chosen)} instances")
    print(markdown_table(summary), flush=True)


if __name__ == "__main__":
    main()
