"""Command line: `rgb2cad STAGE ...`. Each stage reads and writes files (docs/cli.md)."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import click

from rgb2cad import __version__


class _TqdmHandler(logging.Handler):
    """Log lines on stderr that do not tear through a running progress bar."""

    def emit(self, record: logging.LogRecord) -> None:
        from tqdm import tqdm

        try:
            tqdm.write(self.format(record), file=sys.stderr)
        except Exception:
            self.handleError(record)


def _setup_logging(verbose: int, quiet: bool) -> None:
    level = logging.ERROR if quiet else (logging.DEBUG if verbose else logging.INFO)
    handler = _TqdmHandler()
    handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
    root = logging.getLogger("rgb2cad")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False
    # trimesh prints a traceback for every texture it cannot find (BOP models name one);
    # the geometry still loads, so only its errors are worth showing.
    logging.getLogger("trimesh").setLevel(logging.DEBUG if verbose > 1 else logging.CRITICAL)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="rgb2cad")
@click.option("-v", "--verbose", count=True,
              help="More diagnostics on stderr (-vv: also trimesh's).")
@click.option("-q", "--quiet", is_flag=True, help="Only errors on stderr; no progress bars.")
@click.pass_context
def main(ctx: click.Context, verbose: int, quiet: bool) -> None:
    """rgb2cad: the 3D pose of an object in an RGB photo, from its textureless CAD model.

    The stages hand over through files: render (CAD to a depth cache), train, export
    (descriptor repositories), estimate (poses in photos) and evaluate.
    """
    _setup_logging(verbose, quiet)
    ctx.obj = {"quiet": quiet}


def _hypothesis_options(command):
    """--view-hypotheses, --verify, --search-candidates, --edge-candidates and
    --template-candidates, shared by estimate and evaluate."""
    command = click.option(
        "--template-candidates", type=click.IntRange(min=0), default=8, show_default=True,
        help="With the edge search, on photos with an object box: the model's edges seen "
             "from 400 directions over the sphere at 72 turns each, fitted to the box and "
             "scored on the photo's edges; this many best distinct ones join the edge "
             "search's candidates (they cover rotations that no match reaches); 0 switches "
             "them off.")(command)
    command = click.option(
        "--edge-candidates", type=click.IntRange(min=0), default=6, show_default=True,
        help="With the search, on colour photos: this many best-fitting distinct candidates, "
             "aligned by edge ICP, are searched again for the fit to the power 0.25 times the "
             "evidence of the photo's edges, against chance, at the model's visible contour "
             "and crease edges, times the squared agreement of its silhouette with the photo's "
             "colours (20 scores each, then the 3 best 80 more); 0 switches the edge search "
             "off.")(command)
    command = click.option(
        "--search-candidates", type=click.IntRange(min=0), default=3, show_default=True,
        help="With --verify: the repository views' rotations, placed on the keypoint map, join "
             "the PnP hypotheses, and this many best-fitting candidates are refined by a local "
             "search of the fit (150 fits each); 0 switches the search off.")(command)
    command = click.option(
        "--verify/--no-verify", default=True, show_default=True,
        help="Pick the pose hypothesis that best fits the photo: the model's silhouette "
             "against branch D's keypoint map, times the agreement of the descriptors at the "
             "projected model keypoints; without it, the most inliers win.")(command)
    return click.option(
        "--view-hypotheses", type=click.IntRange(min=0), default=8, show_default=True,
        help="Besides the PnP on the matches of the most voted views, one PnP on each of this "
             "many most voted views alone.")(command)


def _floats(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise click.BadParameter(f"expected comma-separated numbers, got {text!r}") from None
    return values


@main.command()
@click.option("--cad-dir", type=click.Path(file_okay=False, path_type=Path),
              help="Folder of CAD files (obj, ply, stl, off, glb, gltf), searched recursively; "
                   "an object's id is its path relative to it, without suffix. "
                   "Default: the built-in objects.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("rgb2cad-cache"), show_default=True, help="Render cache folder.")
@click.option("--az-step", type=float, default=15.0, show_default=True,
              help="Azimuth step, degrees.")
@click.option("--el-step", type=float, default=15.0, show_default=True,
              help="Elevation step, degrees; elevations stop short of the poles "
                   "(-75..75 for 15).")
@click.option("--size", type=int, default=224, show_default=True, help="Image side, px.")
@click.option("--fov", "fov_deg", type=float, default=40.0, show_default=True,
              help="Horizontal field of view, degrees (sets the one K of the cache).")
@click.option("--distances", default="1.1,1.4,1.8", show_default=True,
              help="Camera distances as multiples of the distance at which the model's "
                   "bounding sphere fills the view (each >= 1).")
@click.option("--up-axis", type=click.Choice(["x", "y", "z"]), default="z", show_default=True,
              help="The CAD axis that points up; elevation is measured from it.")
@click.option("--workers", type=click.IntRange(min=1), default=2, show_default=True,
              help="Blender processes in parallel (each gets cores/workers threads).")
@click.option("--timeout", "timeout_s", type=float, default=None,
              help="Seconds before one object's render is abandoned "
                   "[default: 120 + 0.5 per view].")
@click.option("--rgbd-views", type=click.IntRange(min=0), default=0, show_default=True,
              help="Also render this many colour views per object with randomised materials, "
                   "lights, background and clutter, with aligned object depth (training pairs "
                   "for the RGB branch; OUT/rgbd/).")
@click.option("--rgbd-samples", type=click.IntRange(min=1), default=16, show_default=True,
              help="Cycles samples per pixel of the colour views.")
@click.option("--rgbd-seed", type=int, default=0, show_default=True,
              help="Seed of the colour views' cameras and looks (another seed: held-out views).")
@click.option("--keep-exr", is_flag=True, help="Keep Blender's EXR files under OUT/exr/.")
@click.option("--force", is_flag=True, help="Render again even where a complete shard exists.")
@click.pass_context
def render(ctx, cad_dir, out_dir, az_step, el_step, size, fov_deg, distances, up_axis, workers,
           timeout_s, rgbd_views, rgbd_samples, rgbd_seed, keep_exr, force) -> None:
    """Render CAD models to the depth cache (one HDF5 shard per object).

    Every model is rendered with Blender's Cycles on the CPU from every azimuth and elevation
    step at three distances, as z-depth. Shards are keyed by mesh content and settings: a
    rerun skips finished ones and repairs damaged ones. Exit code 1 if any object failed.
    """
    from rgb2cad.cache.lock import CacheLockedError
    from rgb2cad.pipeline.appearance import RGBDConfig
    from rgb2cad.pipeline.builtin_objects import write_builtin_objects
    from rgb2cad.pipeline.meshes import MeshError
    from rgb2cad.pipeline.render import RenderOptions, render_cache
    from rgb2cad.pipeline.render_config import RenderConfig

    try:
        config = RenderConfig(az_step_deg=az_step, el_step_deg=el_step, size=size,
                              fov_deg=fov_deg, distance_factors=_floats(distances),
                              up_axis=up_axis)
        rgbd = RGBDConfig(views=rgbd_views, size=size, fov_deg=fov_deg, samples=rgbd_samples,
                          seed=rgbd_seed, up_axis=up_axis)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from None
    options = RenderOptions(workers=workers, timeout_s=timeout_s, keep_exr=keep_exr,
                            force=force, progress=not ctx.obj["quiet"])
    if cad_dir is None:
        cad_dir = write_builtin_objects(out_dir / "builtin_cad")
    try:
        summary = render_cache(cad_dir, out_dir, config, options, rgbd=rgbd)
    except (MeshError, FileNotFoundError, CacheLockedError) as exc:
        raise click.ClickException(str(exc)) from None
    rate = summary.views_rendered / summary.seconds if summary.seconds > 0 else 0.0
    click.echo(f"rendered {len(summary.rendered)}, cached {len(summary.cached)}, "
               f"failed {len(summary.failed)} objects; {summary.views_rendered} views in "
               f"{summary.seconds:.1f} s ({rate:.1f} views/s); cache: {out_dir}")
    if not summary.ok:
        ctx.exit(1)


@main.command()
@click.option("--cache", "cache_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("rgb2cad-cache"), show_default=True, help="Render cache to train on.")
@click.option("--out", "run_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("runs/default"), show_default=True,
              help="Run folder: config.json, log.jsonl, checkpoint.pt, model.pt, losses.png.")
@click.option("--mode", type=click.Choice(["alternate", "joint", "baseline-a", "zdda"]),
              default="alternate", show_default=True,
              help="alternate: the paper's three-step schedule; joint: all losses at once; "
                   "baseline-a: depth network only, applied to photos; zdda: only local "
                   "feature alignment on all cells.")
@click.option("--steps", type=click.IntRange(min=1), default=300, show_default=True)
@click.option("--phases", default="0.4,0.3,0.3", show_default=True,
              help="Lengths of alternate's steps (1) depth, (2) RGB branch, (3) joint, "
                   "as fractions of --steps.")
@click.option("--backbone", type=click.Choice(["efficientnet-lite0", "vgg16", "tiny"]),
              default="efficientnet-lite0", show_default=True)
@click.option("--weights", type=click.Path(dir_okay=False, path_type=Path),
              help="Backbone weights: torchvision's VGG16 ImageNet state dict for vgg16 "
                   "(without it vgg16 starts from random weights); efficientnet-lite0 uses "
                   "the packaged ImageNet weights.")
@click.option("--descriptor-dim", type=click.IntRange(min=4), default=2048, show_default=True)
@click.option("--batch", type=click.IntRange(min=1), default=4, show_default=True)
@click.option("--size", type=click.IntRange(min=32), default=224, show_default=True,
              help="Network input side, px (multiple of 16).")
@click.option("--lr", type=float, default=3e-4, show_default=True, help="Adam's learning rate.")
@click.option("--rgbd", default="synthetic", show_default=True,
              help="RGB-D pairs for branches C and D: synthetic (the cache's colour views), "
                   "folder:DIR (real pairs) or pix3d:DIR.")
@click.option("--cross-view/--no-cross-view", default=True, show_default=True,
              help="Posed colour views (synthetic) also teach branch D to match the depth "
                   "descriptors of a nearby grid view, as estimation does (beyond the paper).")
@click.option("--device", default="auto", show_default=True, help="cpu, cuda or auto.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--workers", type=click.IntRange(min=0), default=2, show_default=True,
              help="Data-loader processes.")
@click.option("--checkpoint-every", type=click.IntRange(min=1), default=50, show_default=True)
@click.option("--resume", is_flag=True, help="Continue the run in --out from its checkpoint.")
@click.pass_context
def train(ctx, cache_dir, run_dir, mode, steps, phases, backbone, weights, descriptor_dim, batch,
          size, lr, rgbd, cross_view, device, seed, workers, checkpoint_every, resume) -> None:
    """Train the quadruplet network on a render cache.

    Branches A and B (two depth renders of one object) learn keypoints and descriptors with
    the triplet, relative-pose and mask losses; branch D (RGB) learns to reproduce branch C
    (depth) on aligned RGB-D pairs. Writes RUN/model.pt for export and estimate.
    """
    from rgb2cad.model.network import NetworkConfig
    from rgb2cad.model.train import TrainConfig, TrainError
    from rgb2cad.model.train import train as run_training

    try:
        phase_lengths = _floats(phases)
        if len(phase_lengths) != 3:
            raise click.BadParameter("--phases takes three numbers")
        config = TrainConfig(mode=mode, steps=steps, phases=phase_lengths, batch=batch,
                             size=size, lr=lr, weights=str(weights) if weights else None,
                             rgbd=rgbd, cross_view=cross_view, device=device, seed=seed,
                             workers=workers,
                             checkpoint_every=checkpoint_every,
                             network=NetworkConfig(backbone=backbone,
                                                   descriptor_dim=descriptor_dim))
    except ValueError as exc:
        raise click.UsageError(str(exc)) from None
    try:
        model = run_training(cache_dir, run_dir, config, resume=resume,
                             progress=not ctx.obj["quiet"])
    except (TrainError, FileNotFoundError) as exc:
        raise click.ClickException(str(exc)) from None
    click.echo(f"trained {steps} steps ({mode}, {backbone}); model: {model}")


@main.command()
@click.option("--cache", "cache_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("rgb2cad-cache"), show_default=True, help="Render cache.")
@click.option("--model", "run_dir", type=click.Path(path_type=Path), default=Path("runs/default"),
              show_default=True, help="Training run folder (or its model.pt).")
@click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path),
              default=Path("repository.h5"), show_default=True, help="Repository file.")
@click.option("--objects", multiple=True, help="Object ids to export (repeatable); default all.")
@click.option("--views", type=click.IntRange(min=1), default=20, show_default=True,
              help="Views per object, spread over the view sphere.")
@click.option("--keypoints", type=click.IntRange(min=1), default=100, show_default=True,
              help="Top-scoring keypoints per view.")
@click.option("--force", is_flag=True, help="Rewrite the repository from scratch.")
@click.option("--device", default="cpu", show_default=True)
@click.pass_context
def export(ctx, cache_dir, run_dir, out_path, objects, views, keypoints, force, device) -> None:
    """Build the descriptor repository of a catalogue: for every object, branch A keypoints
    of 20 rendered views, their descriptors and 3D points. Resumable per object; exit code 1
    if any object failed."""
    from rgb2cad.pipeline.export import ExportConfig, ExportError, export_repository

    try:
        summary = export_repository(cache_dir, run_dir, out_path, list(objects) or None,
                                    ExportConfig(views=views, keypoints=keypoints), force,
                                    progress=not ctx.obj["quiet"], device=device)
    except (ExportError, FileNotFoundError, ValueError) as exc:
        raise click.ClickException(str(exc)) from None
    click.echo(f"exported {len(summary['exported'])}, already there {len(summary['skipped'])}, "
               f"failed {len(summary['failed'])} objects; repository: {out_path}")
    if summary["failed"]:
        ctx.exit(1)


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def _images(paths: tuple[Path, ...]) -> list[Path]:
    found = []
    for path in paths:
        if path.is_dir():
            found += sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        else:
            found.append(path)
    return found


@main.command()
@click.argument("images", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--repo", "repo_path", type=click.Path(dir_okay=False, path_type=Path),
              default=Path("repository.h5"), show_default=True, help="Descriptor repository.")
@click.option("--model", "run_dir", type=click.Path(path_type=Path), default=Path("runs/default"),
              show_default=True, help="Training run folder (or its model.pt).")
@click.option("--object", "object_id", help="Match this object only; default: every object "
              "of the repository, reporting the best and the runner-up.")
@click.option("--K", "K_text", help="Intrinsics fx,fy,cx,cy in pixels (OpenCV convention).")
@click.option("--camera", type=click.Path(dir_okay=False, path_type=Path),
              help='JSON file with "cam_K" (9 numbers, row-major).')
@click.option("--focal-mm", type=float, help="Focal length, mm (with --sensor-mm).")
@click.option("--sensor-mm", type=float, help="Sensor width, mm (with --focal-mm).")
@click.option("--bbox", help="The object's box x0,y0,x1,y1 in pixels; default: located in "
              "the photo (see --locate).")
@click.option("--locate/--no-locate", default=True, show_default=True,
              help="Without --bbox, find the object's box first (the keypoint map of the whole "
              "photo, tightened by GrabCut) and report it as located_bbox; --no-locate crops "
              "the whole image instead.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Also write every result to this .json or .h5 file.")
@click.option("--viz", "viz_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Write each photo with the estimated outline and the matched keypoints.")
@click.option("--size", type=click.IntRange(min=32), default=256, show_default=True,
              help="Network input side (16 x 16 = 256 cells at 256 px).")
@_hypothesis_options
@click.option("--device", default="cpu", show_default=True)
@click.pass_context
def estimate(ctx, images, repo_path, run_dir, object_id, K_text, camera, focal_mm, sensor_mm,
             bbox, locate, out_path, viz_dir, size, view_hypotheses, verify,
             search_candidates, edge_candidates, template_candidates, device) -> None:
    """Estimate the object's pose in photos (files or folders of images).

    Prints one JSON line per image: image, object_id, R (rows), t (CAD units), azimuth,
    elevation, inplane (radians), inliers, fit (0..1, how well the pose fits the photo), ok
    (false with a reason when no pose was found), and located_bbox where the object's box was
    located (no --bbox). A box from a detector, where there is one, is better: on the demo's
    views the true boxes give 0.80 Acc_pi/6, located ones 0.57, the whole image 0.46.
    An unreadable image is reported by name and the batch goes on. Needs no Blender.
    """
    import json as json_module

    import numpy as np

    from rgb2cad.cache.repository import read_attrs, read_repository
    from rgb2cad.model.checkpoint import load_model
    from rgb2cad.pipeline.camera_input import CameraError, camera_for_image
    from rgb2cad.pipeline.estimate import EstimateConfig, EstimateError, estimate_image, read_image
    from rgb2cad.pipeline.export import model_sha256
    from rgb2cad.pipeline.overlay import draw_estimate, write_png
    from rgb2cad.pipeline.results import public, write_results

    try:
        model = load_model(run_dir, device)
        repos = read_repository(repo_path, [object_id] if object_id else None)
        exported_with = read_attrs(repo_path)
        if exported_with.get("model_sha256") != model_sha256(model):
            raise click.ClickException(
                f"{repo_path}: exported with another model ({exported_with.get('model_path')});"
                f" run `rgb2cad export --model {run_dir} --out {repo_path}` first")
        box = _floats(bbox) if bbox else None
        if box is not None and len(box) != 4:
            raise click.BadParameter("--bbox takes x0,y0,x1,y1")
    except (FileNotFoundError, KeyError, ValueError, OSError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) else str(exc)
        raise click.ClickException(message) from None
    config = EstimateConfig(size=size, view_hypotheses=view_hypotheses, verify=verify,
                            search_candidates=search_candidates,
                            edge_candidates=edge_candidates,
                            template_candidates=template_candidates, locate=locate)
    records, failures = [], 0
    for path in _images(images):
        try:
            rgb = read_image(path)
            h, w = rgb.shape[:2]
            K = camera_for_image(w, h, K_text, camera, focal_mm, sensor_mm,
                                 warn=not records and not failures)
            record = {"image": str(path), **estimate_image(model, rgb, K, repos, box, config)}
        except (EstimateError, CameraError) as exc:
            failures += 1
            record = {"image": str(path), "ok": False, "reason": str(exc)}
            logging.getLogger("rgb2cad").error("%s", exc)
        else:
            if viz_dir is not None:
                repo = repos[record["object_id"]]
                pose = np.eye(4)
                pose[:3, :3], pose[:3, 3] = record["R"], record["t"]
                write_png(viz_dir / f"{path.stem}.png",
                          draw_estimate(rgb, repo.outline_vertices, repo.outline_faces, K, pose,
                                        record["_inlier_pixels"]))
        records.append(record)
        click.echo(json_module.dumps(public(record)))
    if out_path is not None:
        write_results(out_path, records)
    if failures:
        ctx.exit(1)


@main.command()
@click.option("--dataset", "dataset_spec", required=True,
              help="bop:DIR (BOP layout), pix3d:DIR (pix3d.json) or views:DIR (views.json).")
@click.option("--repo", "repo_path", type=click.Path(dir_okay=False, path_type=Path),
              default=Path("repository.h5"), show_default=True)
@click.option("--model", "run_dir", type=click.Path(path_type=Path), default=Path("runs/default"),
              show_default=True)
@click.option("--method", "methods", multiple=True,
              type=click.Choice(["ours", "template", "random"]),
              help="Methods side by side (repeatable) [default: ours, template, random].")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("evaluation"), show_default=True,
              help="metrics.json, metrics.md, results.json and bop_<method>.csv go here.")
@click.option("--report", "report_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Also write an HTML page with the table and every overlay.")
@click.option("--group-by", type=click.Choice(["object", "category"]), default="object",
              show_default=True)
@click.option("--modality", type=click.Choice(["rgb", "depth"]), default="rgb",
              show_default=True, help="depth: the depth branch on the data set's depth images "
              "(the upper bound of the RGB transfer).")
@click.option("--size", type=click.IntRange(min=32), default=256, show_default=True)
@_hypothesis_options
@click.option("--device", default="cpu", show_default=True)
@click.pass_context
def evaluate(ctx, dataset_spec, repo_path, run_dir, methods, out_dir, report_dir, group_by,
             modality, size, view_hypotheses, verify, search_candidates, edge_candidates,
             template_candidates, device) -> None:
    """Evaluate on an annotated data set with the ground-truth boxes: the paper's Az., El.,
    Pl. accuracy at pi/6, Acc_pi/6 and MedErr per object and overall, for each method."""
    from rgb2cad.cache.repository import read_repository
    from rgb2cad.model.checkpoint import load_model
    from rgb2cad.pipeline.datasets import DatasetError, load_dataset
    from rgb2cad.pipeline.estimate import EstimateConfig
    from rgb2cad.pipeline.evaluate import markdown_table, run_evaluation, tables, write_outputs
    from rgb2cad.pipeline.report import write_report

    try:
        instances, _ = load_dataset(dataset_spec)
        model = load_model(run_dir, device)
        repos = read_repository(repo_path)
    except (DatasetError, FileNotFoundError, ValueError, OSError) as exc:
        raise click.ClickException(str(exc)) from None
    if not instances:
        raise click.ClickException(f"{dataset_spec}: no annotated instances found")
    methods = methods or ("ours", "template", "random")
    config = EstimateConfig(size=size, view_hypotheses=view_hypotheses, verify=verify,
                            search_candidates=search_candidates,
                            edge_candidates=edge_candidates,
                            template_candidates=template_candidates)
    results = run_evaluation(instances, repos, model, tuple(methods), config,
                             progress=not ctx.obj["quiet"], modality=modality)
    summary = tables(results, group_by)
    write_outputs(out_dir, results, summary)
    click.echo(markdown_table(summary), nl=False)
    if report_dir is not None:
        page = write_report(report_dir, summary, results, repos)
        click.echo(f"report: {page}")


@main.command()
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("rgb2cad-demo"), show_default=True, help="Everything goes here.")
@click.option("--minutes", type=click.FloatRange(min=1), default=15.0, show_default=True,
              help="Time budget of the whole demo; training gets what rendering leaves.")
@click.option("--objects", multiple=True, help="Built-in objects to use (repeatable); default "
              "all: chair, table, bed, desk, sofa, mug, hammer, wrench, screwdriver.")
@click.option("--backbone", type=click.Choice(["efficientnet-lite0", "vgg16", "tiny"]),
              default="efficientnet-lite0", show_default=True)
@click.option("--size", type=click.IntRange(min=32), default=224, show_default=True,
              help="Render and network input side, px.")
@click.option("--rgbd-views", type=click.IntRange(min=1), default=40, show_default=True)
@click.option("--test-views", type=click.IntRange(min=1), default=12, show_default=True)
@click.option("--az-step", type=float, default=15.0, show_default=True)
@click.option("--el-step", type=float, default=15.0, show_default=True)
@click.pass_context
def demo(ctx, out_dir, minutes, objects, backbone, size, rgbd_views, test_views, az_step,
         el_step) -> None:
    """The whole method on the built-in objects, in minutes, with pictures.

    Renders, trains within the time budget, exports, and estimates poses in held-out colour
    views with known poses; prints the paper's table beside the template and random
    baselines and writes an HTML report with overlays and the loss plot. A rerun reuses the
    cache and the model.
    """
    from rgb2cad.pipeline.builtin_objects import BUILTIN_OBJECTS
    from rgb2cad.pipeline.demo import DemoConfig, run_demo
    from rgb2cad.pipeline.render_config import RenderConfig

    unknown = [o for o in objects if o not in BUILTIN_OBJECTS]
    if unknown:
        raise click.UsageError(f"unknown built-in object {unknown[0]!r}; choose from "
                               f"{', '.join(BUILTIN_OBJECTS)}")
    config = DemoConfig(minutes=minutes, objects=tuple(objects), backbone=backbone, size=size,
                        render=RenderConfig(az_step_deg=az_step, el_step_deg=el_step, size=size),
                        rgbd_views=rgbd_views, test_views=test_views)
    run_demo(out_dir, config, progress=not ctx.obj["quiet"], echo=click.echo)


if __name__ == "__main__":
    main()
