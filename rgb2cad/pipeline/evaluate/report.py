"""An HTML page with the metrics table and every instance's overlay."""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from rgb2cad.cache.atomic import write_text_atomic
from rgb2cad.cache.repository import ObjectRepository
from rgb2cad.images import read_image
from rgb2cad.pipeline.estimate.overlay import draw_estimate, write_png
from rgb2cad.pipeline.evaluate.run import InstanceResult
from rgb2cad.pipeline.evaluate.tables import markdown_table


def _table_html(markdown: str) -> str:
    rows = [line.strip("|").split("|") for line in markdown.strip().splitlines()]
    head, body = rows[0], rows[2:]
    out = ["<table><tr>" + "".join(f"<th>{html.escape(c.strip())}</th>" for c in head) + "</tr>"]
    out += ["<tr>" + "".join(f"<td>{html.escape(c.strip())}</td>" for c in r) + "</tr>"
            for r in body]
    return "\n".join(out) + "</table>"


def write_report(report_dir: Path, summary: dict, results: dict[str, list[InstanceResult]],
                 repos: dict[str, ObjectRepository], title: str = "rgb2cad evaluation",
                 extra_images: dict[str, str] | None = None) -> Path:
    """report_dir/index.html plus one overlay PNG per instance of the first method: the
    estimate in green, the ground truth in blue, inlier keypoints in yellow."""
    report_dir = Path(report_dir)
    (report_dir / "overlays").mkdir(parents=True, exist_ok=True)
    method = next(iter(results))
    cards = []
    for i, r in enumerate(results[method]):
        repo = repos[r.instance.object_id]
        if r.instance.image is not None:
            rgb = read_image(r.instance.image)
        else:  # depth-only data: show the depth as grey
            depth = r.instance.read("depth")
            grey = np.where(depth > 0, 255 - 200 * depth / max(float(depth.max()), 1e-9), 0)
            rgb = np.repeat(grey.astype(np.uint8)[..., None], 3, axis=2)
        keypoints = r.keypoints if r.keypoints is not None else []
        picture = draw_estimate(rgb, repo.outline_vertices, repo.outline_faces, r.instance.K,
                                r.cam_from_obj if r.ok else None, keypoints,
                                reference=r.instance.cam_from_obj)
        name = f"overlays/{i:05d}.png"
        write_png(report_dir / name, picture)
        err = r.errors["geodesic"]
        caption = (f"{html.escape(r.instance.object_id)}: error {err:.2f} rad"
                   f"{'' if r.ok else ' (failed: ' + html.escape(r.reason) + ')'}, "
                   f"{r.inliers} inliers")
        cards.append(f'<figure><img src="{name}" width="320"><figcaption>{caption}'
                     "</figcaption></figure>")
    extras = "".join(f'<h2>{html.escape(k)}</h2><img src="{html.escape(v)}">'
                     for k, v in (extra_images or {}).items())
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;margin:2em}} table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 8px;text-align:right}} figure{{display:inline-block;
margin:4px}} figcaption{{font-size:12px;max-width:320px}}</style></head><body>
<h1>{html.escape(title)}</h1>
<p>Accuracies at pi/6 of azimuth (Az.), elevation (El.), in-plane rotation (Pl.) and of the
geodesic error (Acc_pi/6); MedErr is the median geodesic error in radians.</p>
{_table_html(markdown_table(summary))}{extras}
<h2>Overlays ({html.escape(method)}): estimate green, ground truth blue, inliers yellow</h2>
{''.join(cards)}</body></html>"""
    write_text_atomic(report_dir / "index.html", page)
    return report_dir / "index.html"
