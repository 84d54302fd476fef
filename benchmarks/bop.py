"""BOP's scores on the real development set (LM-O): the README's flow, then the 367 targets
of its 50 photos estimated from a detector's output and from the annotated boxes.

    python benchmarks/bop.py [--data ../shared/data/real/lmo-dev] [--out real-bench] \\
        [--steps 700] [--rgbd-views 40] [--every 1] [--workers 2] \\
        [--condition detections --condition boxes --condition annotated]

Renders, trains and exports as benchmarks/real.py does (OUT/run and OUT/repository.h5 are
reused where they exist), then for each condition evaluates the BOP'19 targets
(`test_targets_bop19.json`): `detections`, the BOP 2022 default detections of the photos
(`detections/*.json`: a Mask R-CNN trained on synthetic renders; boxes and masks), `boxes`,
the same detections without their masks, and `annotated`, the annotated visible boxes of the
instances. Prints per condition, for ours and the template baseline: AR_MSSD, AR_MSPD, their
mean, Acc_pi/6 of the instances at least half and at least 0.1 visible, the median
translation and depth errors (of the estimates whose box overlaps its instance's by more
than half) and the seconds per photo. No photo's pose, box or mask reaches training.
"""

from __future__ import annotations

import time

import numpy as np
from real import flow_parser, prepared

from rgb2cad.geometry.metrics import summarize
from rgb2cad.pipeline.estimate import EstimateConfig
from rgb2cad.pipeline.evaluate import EvaluateConfig
from rgb2cad.pipeline.evaluate.bop import BopProtocol

CONDITIONS = ("detections", "boxes", "annotated")
NO_MASK = {"mask__weight": 0.0, "mask__keypoints_inside": False}


def _row_line(condition: str, method: str, rows: list, bop: dict, seconds: float) -> str:
    """One line of the table: BOP's scores and the paper's of one method's rows."""
    def acc(visib):
        chosen = [r.errors for r in rows if r.instance.key.get("visib_fract", 1) >= visib]
        return summarize(chosen)["acc_pi6"] if chosen else float("nan")

    near = [r for r in rows if r.ok and r.instance.key.get("det_iou", 1.0) > 0.5]
    t_err = np.median([r.errors["translation"] for r in near]) if near else np.nan
    z_err = np.median([r.errors["depth_rel"] for r in near]) if near else np.nan
    o = bop["overall"]
    return (f"| {condition} | {method} | {o['targets']} | {o['ar_mssd']:.3f} | "
            f"{o['ar_mspd']:.3f} | {o['ar_mean']:.3f} | {acc(0.5):.2f} | {acc(0.1):.2f} | "
            f"{t_err:.1f} | {100 * z_err:.1f}% | {seconds:.2f} |")


def main() -> None:
    from rgb2cad.pipeline.evaluate import run_evaluation

    parser = flow_parser(__doc__.splitlines()[0], every=1)
    parser.add_argument("--condition", action="append", choices=CONDITIONS)
    args = parser.parse_args()
    repos, model, instances, models, variants = prepared(args)
    detections = next(iter(sorted((args.data / "detections").glob("*.json"))))
    lines = ["| condition | method | targets | AR_MSSD | AR_MSPD | mean | Acc_pi/6 >= 0.5 "
             "| Acc_pi/6 >= 0.1 | t err (mm) | depth err | s / photo |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for condition in args.condition or CONDITIONS:
        config = EvaluateConfig(targets=str(args.data / "test_targets_bop19.json"),
                                detections=None if condition == "annotated" else
                                str(detections), every=args.every)
        protocol = BopProtocol.load(f"bop:{args.data}", instances, models, config)
        base = NO_MASK if condition == "boxes" else {}
        for name, overrides in variants:
            estimate = EstimateConfig().replace(**{**base, **overrides})
            methods = ("ours", "template") if args.baselines and name == "ours" \
                else ("ours",)
            start = time.perf_counter()
            results = run_evaluation(protocol.requests, repos, model, methods, estimate,
                                     progress=True, workers=args.workers)
            photos = len({(t["scene_id"], t["im_id"]) for t in protocol.targets})
            wall = (time.perf_counter() - start) / max(photos, 1)
            for method, rows in results.items():
                # Per photo: the method's own seconds (the processes share the photos).
                own = sum(r.seconds for r in rows) / max(photos, 1)
                label = name if method == "ours" else method
                lines.append(_row_line(condition, label, rows, protocol.scores(rows), own))
            print(f"{condition} {name}: {len(protocol.requests)} estimates of "
                  f"{len(protocol.targets)} targets in {photos} photos, {wall:.2f} s per "
                  f"photo of wall time ({args.workers} workers)\n{lines[-1]}", flush=True)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
