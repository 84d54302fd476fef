"""Accuracy on real Pix3D photos (the paper's data set): the README's flow on the dev set.

    python benchmarks/pix3d.py [--data ../shared/data/real/pix3d-dev] [--out pix3d-bench] \
        [--steps 700] [--rgbd-views 40] [--workers 2] [--max-outside 0.01] \
        [--variant 'NAME={"search__...": ...}']

Renders the data set's `model/` folder with `--up-axis y` as the catalogue (so the ids
match), trains the default network for --steps steps (OUT/run is reused when it exists),
exports the repository and evaluates every photo with its annotated box. Prints the paper's
Table 2 (Az., El., Pl. accuracy, Acc_pi/6, MedErr per category, the paper's three
categories first) for ours, the template baseline and random, on all photos and on the
untruncated ones (the annotated pose's silhouette at most --max-outside outside the photo,
`evaluate --max-outside`), and how many estimates ended `not found`. Each --variant (a name
and a JSON object of EstimateConfig.replace overrides) adds an `ours` row set. No photo's
pose, box or mask reaches training: the photos are only evaluated.
"""

from __future__ import annotations

from pathlib import Path

from real import flow_parser, prepared, run_variants

from rgb2cad.pipeline.datasets import load_pix3d, outside_fractions
from rgb2cad.pipeline.evaluate import markdown_table, tables
from rgb2cad.pipeline.render import RenderConfig

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "pix3d-dev"
PAPER_FIRST = ("bed", "chair", "desk")


def by_category(results: dict) -> dict:
    """tables() by category, the paper's three categories first, then the others, then
    overall."""
    out = {}
    for method, groups in tables(results, group_by="category").items():
        order = [g for g in PAPER_FIRST if g in groups]
        order += sorted(g for g in groups if g not in PAPER_FIRST and g != "overall")
        out[method] = {g: groups[g] for g in order + ["overall"]}
    return out


def not_found(rows) -> str:
    refused = [r for r in rows if not r.ok]
    per: dict[str, int] = {}
    for r in refused:
        per[r.instance.key["category"]] = per.get(r.instance.key["category"], 0) + 1
    counts = ", ".join(f"{k} {v}" for k, v in sorted(per.items()))
    return f"{len(refused)} of {len(rows)} not found ({counts})"


def main() -> None:
    parser = flow_parser(__doc__.splitlines()[0], every=1)
    parser.set_defaults(data=SHARED, out=Path("pix3d-bench"))
    parser.add_argument("--max-outside", type=float, default=0.01,
                        help="the clean subset: silhouette share outside the photo at most")
    args = parser.parse_args()
    repos, model, instances, models, variants = prepared(
        args, "model", RenderConfig(up_axis="y"), load_pix3d)
    outside = dict(zip((i.key["img"] for i in instances), outside_fractions(instances, models),
                       strict=True))
    results = {}
    for name, found, per in run_variants(instances, repos, model, variants, args):
        for method, rows in found.items():
            results[name if method == "ours" else method] = rows
        print(f"{name}: {per:.2f} s per photo ({args.workers} workers); "
              f"{not_found(found['ours'])}", flush=True)
    for label, keep in (("all photos", lambda i: True),
                        (f"untruncated (outside <= {args.max_outside})",
                         lambda i: outside[i.key["img"]] <= args.max_outside)):
        chosen = {m: [r for r in rows if keep(r.instance)] for m, rows in results.items()}
        print(f"\n{args.data.name}, {label}: {len(chosen['ours'])} photos")
        print(markdown_table(by_category(chosen)), flush=True)


if __name__ == "__main__":
    main()
