"""How far the photo's edges can place the depth of LM-O's objects: a diagnosis of the
translation error, not a training signal (the annotations only judge).

    python benchmarks/depth_floor.py [--data ../shared/data/real/lmo-dev] [--out real-bench]

Runs the README's flow as benchmarks/bop.py does (OUT reused), estimates the BOP'19 targets
from the default detections, and takes the estimates whose rotation is right (within pi/6
of the annotation, symmetries counted; box overlapping its instance's by more than half).
For each, the edge search's sharp score (the score that sets the winner's depth) is then
maximised at the annotated rotation over image shifts of +-7 px of the 256 px crop and
depths of 0.94-1.06 x the annotated one (a grid, then its neighbours): where the photo's
edges place the object when the rotation is exactly right. Prints, for ours and for that
best placement, the depth's offset from the annotation (median of |offset| and signed) and
the shift, and AR_MSSD of these estimates as they are, at the best placement's depth and at
the annotated depth (their translation moved along its ray), which bounds what a depth fix
alone could gain; then each object's median signed offsets.
"""

from __future__ import annotations

import numpy as np
from real import flow_parser, prepared
from tqdm import tqdm

from rgb2cad.geometry.bop_metrics import MSSD_THRESHOLDS, average_recall, mssd
from rgb2cad.geometry.pose_search import moved_along_ray
from rgb2cad.pipeline.estimate import EstimateConfig
from rgb2cad.pipeline.estimate.detections import decode_rle
from rgb2cad.pipeline.estimate.features import photo_features
from rgb2cad.pipeline.estimate.outline import OutlineCache, outline_centre
from rgb2cad.pipeline.estimate.search import edge_scorers
from rgb2cad.pipeline.evaluate import EvaluateConfig
from rgb2cad.pipeline.evaluate.bop import BopProtocol


def _shifted(cam_from_obj: np.ndarray, centre: np.ndarray, dx: float, dy: float,
             factor: float, focal_px: float) -> np.ndarray:
    """The pose with the point `centre` (3,) moved by (dx, dy) px in the image, then along
    its ray to `factor` x its depth."""
    moved = np.array(cam_from_obj, dtype=np.float64)
    depth = (moved[:3, :3] @ centre + moved[:3, 3])[2]
    moved[:2, 3] += np.array([dx, dy]) * depth / focal_px
    return moved_along_ray(moved, centre, factor)


def best_placement(score, cam_from_obj: np.ndarray, centre: np.ndarray,
                   focal_px: float) -> tuple[float, float, float]:
    """(dx px, dy px, depth factor) of the best score about a pose: a grid of 2 px and 1% of
    depth, then its neighbours at 1 px and 0.25%."""
    def best(grid):
        return max(grid, key=lambda g: score(_shifted(cam_from_obj, centre, *g, focal_px)))

    coarse = best([(dx, dy, f) for dx in range(-6, 7, 2) for dy in range(-6, 7, 2)
                   for f in np.linspace(0.94, 1.06, 13)])
    return best([(coarse[0] + a, coarse[1] + b, coarse[2] + c) for a in (-1, 0, 1)
                 for b in (-1, 0, 1) for c in (-0.005, -0.0025, 0.0, 0.0025, 0.005)])


def _recall(errors: np.ndarray) -> float:
    """AR_MSSD (bop_metrics.average_recall) of one estimate per target, errors (N,) of the
    diameter."""
    return average_recall([(np.array([[e]]), np.ones(1), 1) for e in errors],
                          MSSD_THRESHOLDS, len(errors))


def _depths(row, model, repos, outlines: OutlineCache, protocol: BopProtocol,
            config: EstimateConfig) -> tuple:
    """Of one estimate (an InstanceResult): its depth as a factor of the annotated one, the
    best placement at the annotated rotation (best_placement: depth factor, dx, dy) and the
    estimate's MSSD (of the diameter) as it is, moved along its ray to that placement's
    depth and to the annotated depth."""
    inst = row.instance
    seg = inst.key.get("segmentation")
    features = photo_features(model, inst.read("rgb"), inst.K, inst.bbox, config,
                              decode_rle(seg) if seg else None)
    full = repos[inst.object_id]
    repo = outlines.fit_repository(full, config.verify.fit_faces)
    edges = outlines.edges(full, config.edges.faces, config.verify.fit_faces,
                           config.edges.crease_deg)
    sharp = edge_scorers(features, repo, edges, config)[1]
    centre = outline_centre(repo)
    truth = inst.cam_from_obj
    dx, dy, factor = best_placement(sharp, truth, centre, features.K_crop[0, 0])
    geometry = protocol.geometry[int(inst.object_id.split("_")[-1])]
    points = geometry.points[::max(1, len(geometry.points) // 1000)]

    def depth(pose):
        return (pose[:3, :3] @ centre + pose[:3, 3])[2]

    def relative_mssd(pose):
        return mssd(pose, truth, points, geometry.symmetries) / geometry.diameter

    ours = depth(row.cam_from_obj) / depth(truth)
    return (ours, factor, dx, dy, relative_mssd(row.cam_from_obj),
            relative_mssd(moved_along_ray(row.cam_from_obj, centre, factor / ours)),
            relative_mssd(moved_along_ray(row.cam_from_obj, centre, 1 / ours)))


def main() -> None:
    from rgb2cad.pipeline.evaluate import run_evaluation

    args = flow_parser(__doc__.splitlines()[0], every=1).parse_args()
    repos, model, instances, models, _ = prepared(args)
    detections = next(iter(sorted((args.data / "detections").glob("*.json"))))
    protocol = BopProtocol.load(f"bop:{args.data}", instances, models, EvaluateConfig(
        targets=str(args.data / "test_targets_bop19.json"), detections=str(detections)))
    config = EstimateConfig()
    rows = run_evaluation(protocol.requests, repos, model, ("ours",), config, progress=True,
                          workers=args.workers)["ours"]
    right = [r for r in rows if r.ok and r.instance.key.get("det_iou", 0) > 0.5
             and r.errors["geodesic_sym"] < np.pi / 6]
    outlines = OutlineCache()
    f = np.array([_depths(r, model, repos, outlines, protocol, config)
                  for r in tqdm(right, desc="placements", unit="estimate")])
    print(f"{len(right)} estimates with the rotation right, of {len(rows)} "
          f"({len(protocol.targets)} targets); depth as a factor of the annotated one\n")
    print("| placement | median abs depth offset | median signed | median shift x, y (px) "
          "| AR_MSSD at its depth |")
    print("| --- | --- | --- | --- | --- |")
    print(f"| ours | {100 * np.median(abs(f[:, 0] - 1)):.1f}% | "
          f"{100 * np.median(f[:, 0] - 1):+.1f}% | | {_recall(f[:, 4]):.3f} |")
    print(f"| the edges' best at the annotated rotation | "
          f"{100 * np.median(abs(f[:, 1] - 1)):.1f}% | {100 * np.median(f[:, 1] - 1):+.1f}% | "
          f"{np.median(f[:, 2]):+.0f}, {np.median(f[:, 3]):+.0f} | {_recall(f[:, 5]):.3f} |")
    print(f"| the annotated depth | 0% | 0% | | {_recall(f[:, 6]):.3f} |\n")
    print("| object | estimates | ours: median signed | the edges' best: median signed |")
    print("| --- | --- | --- | --- |")
    objects = np.array([r.instance.object_id for r in right])
    for object_id in sorted(set(objects)):
        mine = f[objects == object_id]
        print(f"| {object_id} | {len(mine)} | {100 * np.median(mine[:, 0] - 1):+.1f}% | "
              f"{100 * np.median(mine[:, 1] - 1):+.1f}% |")


if __name__ == "__main__":
    main()
