"""The command line's options, one stack per stage (cli.py parses them into configs).

Help texts live here, beside the defaults they describe; docs/cli.md is generated from them.
"""

from __future__ import annotations

from pathlib import Path

import click


def _share(ctx, param, value):
    """--shard I/N parsed into a Share (None when absent)."""
    if value is None:
        return None
    from rgb2cad.pipeline.sharding import Share

    try:
        return Share.parse(value)
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None


def _steps(ctx, param, value):
    """--steps: a positive number, or "auto" (model.train_config.auto_steps)."""
    if value == "auto":
        return value
    try:
        steps = int(value)
    except ValueError:
        steps = 0
    if steps < 1:
        raise click.BadParameter(f"a positive number or auto, got {value!r}")
    return steps


def _builtin(ctx, param, value):
    """--objects checked against the built-in objects' names."""
    from rgb2cad.pipeline.render.builtin_objects import BUILTIN_OBJECTS

    unknown = [name for name in value if name not in BUILTIN_OBJECTS]
    if unknown:
        raise click.BadParameter(f"unknown built-in object {unknown[0]!r}; choose from "
                                 f"{', '.join(BUILTIN_OBJECTS)}")
    return value


SHARD_HELP = ("Only share I of N of the catalogue (1 <= I <= N), balanced by mesh size and the "
              "same in every job: N jobs (a Slurm array, N machines) each take one share, into "
              "one shared {into} or N, then `rgb2cad merge` (docs/scaling.md).")


def _ray_options(verb: str, tasks: str, threads: str) -> tuple:
    """--ray and --ray-cpus of a stage that runs on Ray."""
    return (
        click.option("--ray", metavar="auto|ADDRESS", default=None,
                     help=f"{verb} on Ray (pip install 'rgb2cad[ray]'): {tasks}, retried if its "
                          "worker dies. auto: a local Ray runtime of --workers tasks; an address "
                          "(e.g. ray://head:10001): a running cluster, whose nodes share --out."),
        click.option("--ray-cpus", type=click.IntRange(min=1), default=1, show_default=True,
                     help=f"With --ray: CPUs each task declares ({threads} threads)."),
    )


def _stack(*options):
    """One decorator applying click options in the order written (the first on top)."""
    def apply(command):
        for option in reversed(options):
            command = option(command)
        return command
    return apply



# --view-hypotheses, --verify, --search-candidates, --edge-candidates and
# --template-candidates, shared by estimate and evaluate.
HYPOTHESIS_OPTIONS = _stack(
    click.option(
        "--view-hypotheses", type=click.IntRange(min=0), default=4, show_default=True,
        help="Besides the PnP on the matches of the most voted views, one PnP on each of this "
             "many most voted views alone."),
    click.option(
        "--verify/--no-verify", default=True, show_default=True,
        help="Pick the pose hypothesis that best fits the photo: the model's silhouette "
             "against branch D's keypoint map, times the agreement of the descriptors at the "
             "projected model keypoints; without it, the most inliers win."),
    click.option(
        "--search-candidates", type=click.IntRange(min=0), default=3, show_default=True,
        help="With --verify: the repository views' rotations, placed on the keypoint map, join "
             "the PnP hypotheses, and this many best-fitting candidates are refined by a local "
             "search of the fit (30 fits each); 0 switches the search off."),
    click.option(
        "--edge-candidates", type=click.IntRange(min=0), default=3, show_default=True,
        help="With the search, on colour photos: this many best-fitting distinct candidates, "
             "aligned by edge ICP, are searched again for the fit to the power 0.25 times the "
             "evidence of the photo's edges, against chance, at the model's visible contour "
             "and crease edges, times the squared agreement of its silhouette with the photo's "
             "colours (with the edge templates' starts, the 8 best aligned, those within "
             "0.8 of the best score, get 20 scores each, then the 3 best, within 0.85, 60 "
             "more); 0 switches the edge search off."),
    click.option(
        "--template-candidates", type=click.IntRange(min=0), default=12, show_default=True,
        help="With the edge search, on photos with an object box: the model's edges seen "
             "from 400 directions over the sphere at 72 turns each, fitted to the box and "
             "scored on the photo's edges; this many best distinct ones join the edge "
             "search's candidates (they cover rotations that no match reaches); 0 switches "
             "them off."),
    click.option(
        "--min-score", type=click.FloatRange(min=0.0, max=1.0), default=0.15,
        show_default=True,
        help="With --verify: a best pose whose evidence (how far the photo's colours and "
             "edges at it rise above the photo's chance level, 0..1, `evidence` in the "
             "results) is below this counts as not found (ok false, reason \"object not "
             "found\"). The default refuses photos with no object (noise, blank, smooth) "
             "and keeps right poses, calibrated on renders (benchmarks/not_found.py); on "
             "renders 0.7 also refuses another object's photo, but on real photos it would "
             "refuse most right poses too. 0 reports every pose as found."),
)


RENDER_OPTIONS = _stack(
    click.option("--cad-dir", type=click.Path(file_okay=False, path_type=Path),
                 help="Folder of CAD files (obj, ply, stl, off, glb, gltf), searched recursively; "
                      "an object's id is its path relative to it, without suffix. "
                      "Default: the built-in objects."),
    click.option("--pix3d-pairs", "pix3d_dir", type=click.Path(file_okay=False, path_type=Path),
                 help="Instead of a CAD folder: render the training pairs of a Pix3D folder (each "
                      "photo cropped around its object, with the model's depth at the annotated "
                      "pose) into OUT/pix3d_pairs/, at --size; then train with --rgbd "
                      "pix3d:DIR."),
    click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
                 default=Path("rgb2cad-cache"), show_default=True, help="Render cache folder."),
    click.option("--az-step", type=float, default=15.0, show_default=True,
                 help="Azimuth step, degrees."),
    click.option("--el-step", type=float, default=15.0, show_default=True,
                 help="Elevation step, degrees; elevations stop short of the poles "
                      "(-75..75 for 15)."),
    click.option("--size", type=int, default=224, show_default=True, help="Image side, px."),
    click.option("--fov", "fov_deg", type=float, default=40.0, show_default=True,
                 help="Horizontal field of view, degrees (sets the one K of the cache)."),
    click.option("--distances", default="1.1,1.4,1.8", show_default=True,
                 help="Camera distances as multiples of the distance at which the model's "
                      "bounding sphere fills the view (each >= 1)."),
    click.option("--up-axis", type=click.Choice(["x", "y", "z"]), default="z", show_default=True,
                 help="The CAD axis that points up; elevation is measured from it."),
    click.option("--workers", type=click.IntRange(min=1), default=2, show_default=True,
                 help="Blender processes in parallel (each gets cores/workers threads)."),
    click.option("--timeout", "timeout_s", type=float, default=None,
                 help="Seconds before one object's render is abandoned "
                      "[default: 120 + 0.5 per view]."),
    click.option("--rgbd-views", type=click.IntRange(min=0), default=0, show_default=True,
                 help="Also render this many colour views per object with randomised materials, "
                      "lights, background and clutter, with aligned object depth (training pairs "
                      "for the RGB branch; OUT/rgbd/)."),
    click.option("--rgbd-samples", type=click.IntRange(min=1), default=16, show_default=True,
                 help="Cycles samples per pixel of the colour views."),
    click.option("--rgbd-seed", type=int, default=0, show_default=True,
                 help="Seed of the colour views' cameras and looks (another seed: held-out "
                      "views)."),
    click.option("--keep-exr", is_flag=True, help="Keep Blender's EXR files under OUT/exr/."),
    click.option("--force", is_flag=True, help="Render again even where a complete shard exists."),
    click.option("--shard", callback=_share, metavar="I/N",
                 help=SHARD_HELP.format(into="cache folder (its index.json is rebuilt as each "
                                             "share finishes)")),
    *_ray_options("Render", "one task per object, each one Blender process", "Blender's"),
)


TRAIN_OPTIONS = _stack(
    click.option("--cache", "cache_dir", type=click.Path(file_okay=False, path_type=Path),
                 default=Path("rgb2cad-cache"), show_default=True,
                 help="Render cache to train on."),
    click.option("--out", "run_dir", type=click.Path(file_okay=False, path_type=Path),
                 default=Path("runs/default"), show_default=True,
                 help="Run folder: config.json, log.jsonl, checkpoint.pt, model.pt, losses.png."),
    click.option("--mode", type=click.Choice(["alternate", "joint", "baseline-a", "zdda"]),
                 default="alternate", show_default=True,
                 help="alternate: the paper's three-step schedule; joint: all losses at once; "
                      "baseline-a: depth network only, applied to photos; zdda: only local "
                      "feature alignment on all cells."),
    click.option("--steps", default="auto", show_default=True, callback=_steps,
                 metavar="N|auto",
                 help="Training steps: a number, or auto: 700 up to 22 objects, then 700 x "
                      "objects / 22, rounded up to 100 (1400 for 44; 0.8-1.2 s a step on 2 "
                      "CPU cores with the default network)."),
    click.option("--phases", default="0.4,0.3,0.3", show_default=True,
                 help="Lengths of alternate's steps (1) depth, (2) RGB branch, (3) joint, "
                      "as fractions of --steps."),
    click.option("--backbone", type=click.Choice(["efficientnet-lite0", "vgg16", "tiny"]),
                 default="efficientnet-lite0", show_default=True),
    click.option("--weights", type=click.Path(dir_okay=False, path_type=Path),
                 help="Backbone weights: torchvision's VGG16 ImageNet state dict for vgg16 "
                      "(without it vgg16 starts from random weights); efficientnet-lite0 uses "
                      "the packaged ImageNet weights."),
    click.option("--init", type=click.Path(exists=True, path_type=Path),
                 help="A trained run (its folder or model.pt) to start from instead of the "
                      "ImageNet weights: fine-tune it on a grown catalogue. Its network "
                      "options (--backbone, --descriptor-dim) are used."),
    click.option("--descriptor-dim", type=click.IntRange(min=4), default=2048, show_default=True),
    click.option("--batch", type=click.IntRange(min=1), default=4, show_default=True),
    click.option("--size", type=click.IntRange(min=32), default=224, show_default=True,
                 help="Network input side, px (multiple of 16)."),
    click.option("--lr", type=float, default=3e-4, show_default=True, help="Adam's learning rate."),
    click.option("--rgbd", default="synthetic", show_default=True,
                 help="RGB-D pairs for branches C and D: synthetic (the cache's colour views), "
                      "folder:DIR (real pairs) or pix3d:DIR (the pairs that `rgb2cad render "
                      "--pix3d-pairs DIR` rendered into the cache)."),
    click.option("--cross-view/--no-cross-view", default=True, show_default=True,
                 help="Posed colour views (synthetic) also teach branch D to match the depth "
                      "descriptors of a nearby grid view, as estimation does (beyond the paper)."),
    click.option("--device", default="auto", show_default=True, help="cpu, cuda or auto."),
    click.option("--seed", type=int, default=0, show_default=True),
    click.option("--workers", type=click.IntRange(min=0), default=2, show_default=True,
                 help="Data-loader processes."),
    click.option("--checkpoint-every", type=click.IntRange(min=1), default=50, show_default=True),
    click.option("--resume", is_flag=True, help="Continue the run in --out from its checkpoint."),
)


EXPORT_OPTIONS = _stack(
    click.option("--cache", "cache_dir", type=click.Path(file_okay=False, path_type=Path),
                 default=Path("rgb2cad-cache"), show_default=True, help="Render cache."),
    click.option("--model", "run_dir", type=click.Path(path_type=Path),
                 default=Path("runs/default"),
                 show_default=True, help="Training run folder (or its model.pt)."),
    click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path),
                 default=Path("repository.h5"), show_default=True, help="Repository file."),
    click.option("--objects", multiple=True,
                 help="Object ids to export (repeatable); default all."),
    click.option("--views", type=click.IntRange(min=1), default=20, show_default=True,
                 help="Views per object, spread over the view sphere."),
    click.option("--keypoints", type=click.IntRange(min=1), default=100, show_default=True,
                 help="Top-scoring keypoints per view."),
    click.option("--force", is_flag=True, help="Rewrite the repository from scratch (with "
                                               "--shard: export that share's objects again)."),
    click.option("--device", default="cpu", show_default=True),
    click.option("--shard", callback=_share, metavar="I/N",
                 help=SHARD_HELP.format(into="repository (each object a part of its own, merged "
                                             "under a lock)")),
    *_ray_options("Export", "--workers tasks, each one share of the objects into this "
                  "repository", "torch's"),
    click.option("--workers", type=click.IntRange(min=1), default=2, show_default=True,
                 help="With --ray: tasks (shares) at once."),
)


MERGE_OPTIONS = _stack(
    click.argument("out", type=click.Path(path_type=Path)),
    click.argument("sources", nargs=-1, type=click.Path(exists=True, path_type=Path)),
)


ESTIMATE_OPTIONS = _stack(
    click.argument("images", nargs=-1, required=True, type=click.Path(path_type=Path)),
    click.option("--repo", "repo_path", type=click.Path(dir_okay=False, path_type=Path),
                 default=Path("repository.h5"), show_default=True, help="Descriptor repository."),
    click.option("--model", "run_dir", type=click.Path(path_type=Path),
                 default=Path("runs/default"),
                 show_default=True, help="Training run folder (or its model.pt)."),
    click.option("--object", "object_id", help="Match this object only; default: every object "
                 "of the repository, reporting the best and the runner-up."),
    click.option("--K", "K_text", help="Intrinsics fx,fy,cx,cy in pixels (OpenCV convention)."),
    click.option("--camera", type=click.Path(dir_okay=False, path_type=Path),
                 help='JSON file with "cam_K" (9 numbers, row-major).'),
    click.option("--focal-mm", type=float, help="Focal length, mm (with --sensor-mm)."),
    click.option("--sensor-mm", type=float, help="Sensor width, mm (with --focal-mm)."),
    click.option("--bbox", help="The object's box x0,y0,x1,y1 in pixels; default: located in "
                 "the photo (see --locate)."),
    click.option("--detections", type=click.Path(dir_okay=False, path_type=Path),
                 help="A detector's output, a JSON list of {image, bbox [x, y, w, h], score, "
                      "segmentation (COCO RLE), object_id}: each detection of a photo is "
                      "estimated with its box and mask (one JSON line each, with detection "
                      "and detection_score) instead of --bbox (docs/formats.md)."),
    click.option("--locate/--no-locate", default=True, show_default=True,
                 help="Without --bbox, find the object's box first (the keypoint map of the whole "
                 "photo, tightened by GrabCut) and report it as located_bbox; --no-locate crops "
                 "the whole image instead."),
    click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path),
                 help="Also write every result to this .json or .h5 file; a batch stopped and "
                 "run again with the same --out skips the images it had finished."),
    click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
                 help="Processes sharing the images (each with cores / workers threads and its "
                 "own model); with more than one, the JSON lines come as images finish."),
    click.option("--viz", "viz_dir", type=click.Path(file_okay=False, path_type=Path),
                 help="Write each photo with the estimated outline and the matched keypoints."),
    click.option("--size", type=click.IntRange(min=32), default=256, show_default=True,
                 help="Network input side (16 x 16 = 256 cells at 256 px)."),
    HYPOTHESIS_OPTIONS,
    click.option("--device", default="cpu", show_default=True),
)


EVALUATE_OPTIONS = _stack(
    click.option("--dataset", "dataset_spec", required=True,
                 help="bop:DIR (BOP layout), pix3d:DIR (pix3d.json) or views:DIR (views.json)."),
    click.option("--repo", "repo_path", type=click.Path(dir_okay=False, path_type=Path),
                 default=Path("repository.h5"), show_default=True),
    click.option("--model", "run_dir", type=click.Path(path_type=Path),
                 default=Path("runs/default"),
                 show_default=True),
    click.option("--method", "methods", multiple=True,
                 type=click.Choice(["ours", "template", "random"]),
                 help="Methods side by side (repeatable) [default: ours, template, random]."),
    click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
                 default=Path("evaluation"), show_default=True,
                 help="metrics.json, metrics.md, results.json and bop_<method>.csv go here."),
    click.option("--report", "report_dir", type=click.Path(file_okay=False, path_type=Path),
                 help="Also write an HTML page with the table and every overlay."),
    click.option("--group-by", type=click.Choice(["object", "category"]), default="object",
                 show_default=True),
    click.option("--modality", type=click.Choice(["rgb", "depth"]), default="rgb",
                 show_default=True, help="depth: the depth branch on the data set's depth images "
                 "(the upper bound of the RGB transfer)."),
    click.option("--min-visib", type=click.FloatRange(0.0, 1.0), default=0.0,
                 show_default=True,
                 help="Only instances at least this visible (BOP's visib_fract; 0.5 for the "
                      "real-photo headline figure, 0.1 as BOP does)."),
    click.option("--max-outside", type=click.FloatRange(0.0, 1.0), default=1.0,
                 show_default=True,
                 help="Only instances whose object, at its annotated pose, lies at most this "
                      "share outside the photo (0: untruncated; Pix3D leaves truncation "
                      "unknown outside its clean list)."),
    click.option("--every", type=click.IntRange(min=1), default=1, show_default=True,
                 help="Every n-th image of the data set only (a quicker, smaller sample)."),
    click.option("--targets", type=click.Path(dir_okay=False, path_type=Path),
                 help="BOP's protocol: estimate exactly the targets of this list "
                      "(test_targets_bop19.json), up to inst_count instances an image and "
                      "object, and add AR_MSSD and AR_MSPD to the tables (bop:DIR only; "
                      "--min-visib does not apply)."),
    click.option("--detections", type=click.Path(dir_okay=False, path_type=Path),
                 help="With --targets: a detector's output in the BOP default-detections "
                      "format (boxes, COCO RLE masks, scores); each target's best-scoring "
                      "detections are estimated instead of the annotated boxes."),
    click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
                 help="Processes sharing the images (each with cores / workers threads), or "
                      "with --ray Ray actors."),
    *_ray_options("Evaluate", "--workers actors, each with one model, sharing the images",
                  "torch's"),
    click.option("--size", type=click.IntRange(min=32), default=256, show_default=True),
    HYPOTHESIS_OPTIONS,
    click.option("--device", default="cpu", show_default=True),
)


DEMO_OPTIONS = _stack(
    click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
                 default=Path("rgb2cad-demo"), show_default=True, help="Everything goes here."),
    click.option("--minutes", type=click.FloatRange(min=1), default=15.0, show_default=True,
                 help="Time budget of the whole demo; training gets what rendering leaves."),
    click.option("--objects", multiple=True, callback=_builtin,
                 help="Built-in objects to use (repeatable); default "
                 "all: chair, table, bed, desk, sofa, mug, hammer, wrench, screwdriver."),
    click.option("--backbone", type=click.Choice(["efficientnet-lite0", "vgg16", "tiny"]),
                 default="efficientnet-lite0", show_default=True),
    click.option("--size", type=click.IntRange(min=32), default=224, show_default=True,
                 help="Render and network input side, px."),
    click.option("--rgbd-views", type=click.IntRange(min=1), default=40, show_default=True),
    click.option("--test-views", type=click.IntRange(min=1), default=12, show_default=True),
    click.option("--az-step", type=float, default=15.0, show_default=True),
    click.option("--el-step", type=float, default=15.0, show_default=True),
)

