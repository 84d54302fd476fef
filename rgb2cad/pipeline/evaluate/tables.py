"""The paper's tables of a set of results, and the files evaluate writes (docs/formats.md)."""

from __future__ import annotations

import json
from pathlib import Path

from rgb2cad.cache.atomic import write_text_atomic
from rgb2cad.geometry.metrics import summarize
from rgb2cad.pipeline.evaluate.run import InstanceResult


def tables(results: dict[str, list[InstanceResult]], group_by: str = "object") -> dict:
    """{method: {group: summary, ..., "overall": summary}}; group by object id or category."""
    out = {}
    for method, rows in results.items():
        groups: dict[str, list[dict]] = {}
        for r in rows:
            key = r.instance.key.get("category") if group_by == "category" else None
            groups.setdefault(key or r.instance.object_id, []).append(r.errors)
        out[method] = {g: summarize(e) for g, e in sorted(groups.items())}
        out[method]["overall"] = summarize([r.errors for r in rows])
    return out


def _or_dash(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def markdown_table(summary: dict) -> str:
    """The paper's table: Az., El., Pl. accuracy at pi/6, Acc_pi/6 and MedErr (radians),
    then the same two up to the objects' symmetries (equal where there are none), and the
    median translation error (model units) and depth error (% of the depth) of the found."""
    lines = ["| method | object | n | Az. | El. | Pl. | Acc_pi/6 | MedErr | Acc_pi/6 sym "
             "| MedErr sym | t err | depth err |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for method, groups in summary.items():
        for group, s in groups.items():
            if not s.get("n"):
                continue
            lines.append(f"| {method} | {group} | {s['n']} | {s['az_acc']:.2f} | "
                         f"{s['el_acc']:.2f} | {s['pl_acc']:.2f} | {s['acc_pi6']:.2f} | "
                         f"{s['med_err']:.3f} | {s['acc_pi6_sym']:.2f} | "
                         f"{s['med_err_sym']:.3f} | {_or_dash(s.get('med_t_err'), '.3g')} | "
                         f"{_or_dash(s.get('med_depth_err'), '.1%')} |")
    return "\n".join(lines) + "\n"


def all_tables(summary: dict, bop: dict | None) -> str:
    """The paper's table, and BOP's after it where there are BOP scores (metrics.md)."""
    return markdown_table(summary) + ("" if bop is None else "\n" + bop_table(bop))


def bop_table(bop: dict) -> str:
    """BOP's scores per method and object: targets, AR_MSSD, AR_MSPD and their mean."""
    lines = ["| method | object | targets | AR_MSSD | AR_MSPD | mean |",
             "| --- | --- | --- | --- | --- | --- |"]
    for method, groups in bop.items():
        for group, s in groups.items():
            lines.append(f"| {method} | {group} | {s['targets']} | {s['ar_mssd']:.3f} | "
                         f"{s['ar_mspd']:.3f} | {s['ar_mean']:.3f} |")
    return "\n".join(lines) + "\n"


def bop_csv(rows: list[InstanceResult]) -> str:
    """BOP results: scene_id,im_id,obj_id,score,R,t,time (R row-major, t in model units):
    every estimate with a pose, found or not (its confidence ranks it: `score`), and in
    `time` the seconds of all the estimates of its image (the detections' not counted)."""
    lines = ["scene_id,im_id,obj_id,score,R,t,time"]
    per_image: dict[tuple, float] = {}
    for r in rows:
        k = r.instance.key
        if "scene_id" in k:
            per_image[(k["scene_id"], k["im_id"])] = per_image.get((k["scene_id"], k["im_id"]),
                                                                   0.0) + r.seconds
    for r in rows:
        k = r.instance.key
        if "scene_id" not in k or r.score is None:
            continue
        R = " ".join(f"{v:.6f}" for v in r.cam_from_obj[:3, :3].ravel())
        t = " ".join(f"{v:.4f}" for v in r.cam_from_obj[:3, 3])
        lines.append(f"{k['scene_id']},{k['im_id']},{k['obj_id']},{r.score:.6f},{R},{t},"
                     f"{per_image[(k['scene_id'], k['im_id'])]:.4f}")
    return "\n".join(lines) + "\n"


def write_outputs(out_dir: Path, results: dict[str, list[InstanceResult]], summary: dict,
                  bop: dict | None = None) -> None:
    """metrics.json ({"bop": ...} beside the methods with BOP scores), metrics.md,
    results.json and each method's bop_<method>.csv (docs/formats.md)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = summary if bop is None else {**summary, "bop": bop}
    write_text_atomic(out_dir / "metrics.json", json.dumps(metrics, indent=1) + "\n")
    write_text_atomic(out_dir / "metrics.md", all_tables(summary, bop))
    per_instance = [{"method": m, "image": str(r.instance.image),
                     "object_id": r.instance.object_id, "ok": r.ok, "inliers": r.inliers,
                     "errors": r.errors, "R": r.cam_from_obj[:3, :3].tolist(),
                     "t": r.cam_from_obj[:3, 3].tolist(), "reason": r.reason,
                     "fit": r.fit, "evidence": r.evidence, "score": r.score,
                     "seconds": r.seconds,
                     **{k: v for k, v in r.instance.key.items() if k != "segmentation"}}
                    for m, rows in results.items() for r in rows]
    write_text_atomic(out_dir / "results.json", json.dumps(per_instance, indent=1) + "\n")
    for method, rows in results.items():
        if any("scene_id" in r.instance.key for r in rows):
            write_text_atomic(out_dir / f"bop_{method}.csv", bop_csv(rows))
