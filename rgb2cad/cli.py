"""Command line: `rgb2cad STAGE ...`. Each command parses its options (cli_options) into the
stage's config, calls the stage's entry function and prints its summary (docs/cli.md)."""

from __future__ import annotations

import json

import click

from rgb2cad import __version__
from rgb2cad.cli_configs import (
    box_option,
    estimate_config,
    evaluate_config,
    floats,
    render_settings,
)
from rgb2cad.cli_logging import click_error, setup_logging
from rgb2cad.cli_options import (
    DEMO_OPTIONS,
    ESTIMATE_OPTIONS,
    EVALUATE_OPTIONS,
    EXPORT_OPTIONS,
    MERGE_OPTIONS,
    RENDER_OPTIONS,
    TRAIN_OPTIONS,
)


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
    setup_logging(verbose, quiet)
    ctx.obj = {"quiet": quiet}


@main.command()
@RENDER_OPTIONS
@click.pass_context
def render(ctx, **o) -> None:
    """Render CAD models to the depth cache (one HDF5 shard per object).

    Every model is rendered with Blender's Cycles on the CPU from every azimuth and elevation
    step at three distances, as z-depth. Shards are keyed by mesh content and settings: a
    rerun skips finished ones and repairs damaged ones. Exit code 1 if any object failed.
    """
    from rgb2cad.cache.lock import CacheLockedError
    from rgb2cad.pipeline.meshes import MeshError
    from rgb2cad.pipeline.ray_runtime import RayUnavailableError
    from rgb2cad.pipeline.render import render_cache
    from rgb2cad.pipeline.render.builtin_objects import write_builtin_objects

    progress = not ctx.obj["quiet"]
    if o["pix3d_dir"] is not None:
        from rgb2cad.pipeline.render.pix3d_pairs import render_pix3d_pairs

        shards = render_pix3d_pairs(o["pix3d_dir"], o["out_dir"] / "pix3d_pairs", o["size"],
                                    progress=progress)
        click.echo(f"{len(shards)} pairs shards in {o['out_dir'] / 'pix3d_pairs'}")
        return
    config, rgbd, options = render_settings(o, progress)
    cad_dir = o["cad_dir"] or write_builtin_objects(o["out_dir"] / "builtin_cad")
    try:
        summary = render_cache(cad_dir, o["out_dir"], config, options, rgbd=rgbd)
    except Exception as exc:
        raise click_error(exc, "render", (MeshError, FileNotFoundError, CacheLockedError,
                                          RayUnavailableError)) from None
    rate = summary.views_rendered / summary.seconds if summary.seconds > 0 else 0.0
    click.echo(f"rendered {len(summary.rendered)}, cached {len(summary.cached)}, "
               f"failed {len(summary.failed)} objects; {summary.views_rendered} views in "
               f"{summary.seconds:.1f} s ({rate:.1f} views/s); cache: {o['out_dir']}")
    if not summary.ok:
        ctx.exit(1)


@main.command()
@TRAIN_OPTIONS
@click.pass_context
def train(ctx, **o) -> None:
    """Train the quadruplet network on a render cache.

    Branches A and B (two depth renders of one object) learn keypoints and descriptors with
    the triplet, relative-pose and mask losses; branch D (RGB) learns to reproduce branch C
    (depth) on aligned RGB-D pairs. Writes RUN/model.pt for export and estimate.
    """
    from rgb2cad.model.network import NetworkConfig
    from rgb2cad.model.train import TrainConfig, TrainError
    from rgb2cad.model.train import train as run_training

    try:
        config = TrainConfig(
            mode=o["mode"], steps=o["steps"], phases=floats(o["phases"], 3, "--phases"),
            batch=o["batch"], size=o["size"], lr=o["lr"],
            weights=str(o["weights"]) if o["weights"] else None,
            init=str(o["init"]) if o["init"] else None, rgbd=o["rgbd"],
            cross_view=o["cross_view"], device=o["device"], seed=o["seed"],
            workers=o["workers"], checkpoint_every=o["checkpoint_every"],
            network=NetworkConfig(backbone=o["backbone"], descriptor_dim=o["descriptor_dim"]))
    except ValueError as exc:
        raise click.UsageError(str(exc)) from None
    try:
        summary = run_training(o["cache_dir"], o["run_dir"], config, resume=o["resume"],
                               progress=not ctx.obj["quiet"])
    except Exception as exc:
        raise click_error(exc, "train", (TrainError, FileNotFoundError)) from None
    click.echo(f"trained {summary.steps} steps ({config.mode}, {o['backbone']}); "
               f"model: {summary.model_path}")


@main.command()
@EXPORT_OPTIONS
@click.pass_context
def export(ctx, **o) -> None:
    """Build the descriptor repository of a catalogue: for every object, branch A keypoints
    of 20 rendered views, their descriptors and 3D points. Resumable per object; exit code 1
    if any object failed."""
    from rgb2cad.pipeline.export import ExportConfig, ExportError, export_repository
    from rgb2cad.pipeline.ray_export import export_on_ray
    from rgb2cad.pipeline.ray_runtime import RayUnavailableError

    if o["ray"] and o["shard"]:
        raise click.UsageError("--ray runs every share itself; give --ray or --shard")
    args = (o["cache_dir"], o["run_dir"], o["out_path"])
    config, objects, quiet = (ExportConfig(views=o["views"], keypoints=o["keypoints"]),
                              list(o["objects"]) or None, ctx.obj["quiet"])
    try:
        if o["ray"]:
            summary = export_on_ray(*args, o["ray"], o["workers"], objects, config, o["force"],
                                    o["device"], o["ray_cpus"], progress=not quiet)
        else:
            summary = export_repository(*args, objects, config, o["force"], progress=not quiet,
                                        device=o["device"], shard=o["shard"])
    except Exception as exc:
        raise click_error(exc, "export", (ExportError, FileNotFoundError, ValueError,
                                          RayUnavailableError)) from None
    click.echo(f"exported {len(summary.exported)}, already there {len(summary.skipped)}, "
               f"failed {len(summary.failed)} objects; repository: {o['out_path']}")
    if not summary.ok:
        ctx.exit(1)


@main.command()
@MERGE_OPTIONS
def merge(out, sources) -> None:
    """Merge what share jobs (--shard I/N) wrote: render caches or repositories.

    `rgb2cad merge OUT CACHE...` copies the caches' shards into the cache OUT and writes its
    index.json; `rgb2cad merge CACHE` alone rebuilds the index of a cache that shares were
    rendered into. `rgb2cad merge OUT.h5 REPO.h5...` writes one repository of theirs (one
    model). The result is what one job over the whole catalogue writes.
    """
    from rgb2cad.cache.lock import CacheLockedError
    from rgb2cad.pipeline.merge import merge_outputs

    try:
        click.echo(merge_outputs(out, list(sources)))
    except Exception as exc:
        raise click_error(exc, "merge", (OSError, ValueError, CacheLockedError)) from None


@main.command()
@ESTIMATE_OPTIONS
@click.pass_context
def estimate(ctx, **o) -> None:
    """Estimate the object's pose in photos (files or folders of images).

    Prints one JSON line per image: image, object_id, R (rows), t (CAD units), azimuth,
    elevation, inplane (radians), inliers, fit (0..1, how well the pose fits the photo),
    evidence (0..1, how far the photo supports it above chance), ok (false with a reason when
    no pose was found, or its evidence is below --min-score), and located_bbox where the
    object's box was located (no --bbox). A box from a detector, where there is one, is
    better: on the demo's views the true boxes give 0.80 Acc_pi/6, located ones 0.57, the
    whole image 0.46.
    An unreadable image is reported by name and the batch goes on. Needs no Blender.
    """
    from rgb2cad.pipeline.estimate import CameraOptions, run_estimate

    box = box_option(o["bbox"])
    camera = CameraOptions(o["K_text"], o["camera"], o["focal_mm"], o["sensor_mm"])
    try:
        summary = run_estimate(
            list(o["images"]), o["run_dir"], o["repo_path"], estimate_config(o), camera, box,
            o["object_id"], o["out_path"], o["viz_dir"], o["device"],
            on_result=lambda r: click.echo(json.dumps(r.to_json())), workers=o["workers"],
            progress=not ctx.obj["quiet"], detections=o["detections"])
    except Exception as exc:
        raise click_error(exc, "estimate", (KeyError, ValueError, OSError)) from None
    if not summary.ok:
        ctx.exit(1)


@main.command()
@EVALUATE_OPTIONS
@click.pass_context
def evaluate(ctx, **o) -> None:
    """Evaluate on an annotated data set with the ground-truth boxes: the paper's Az., El.,
    Pl. accuracy at pi/6, Acc_pi/6 and MedErr per object and overall, for each method; with
    --targets (BOP data sets) BOP's protocol: the targets only, from --detections (else the
    annotated boxes), AR_MSSD and AR_MSPD too, bop_<method>.csv as BOP's results file."""
    from rgb2cad.pipeline.evaluate import evaluate as run_evaluate

    config = evaluate_config(o)
    try:
        summary = run_evaluate(o["dataset_spec"], o["run_dir"], o["repo_path"], o["out_dir"],
                               config, o["report_dir"], progress=not ctx.obj["quiet"])
    except Exception as exc:  # RuntimeError: Ray's too
        raise click_error(exc, "evaluate", (ValueError, OSError, RuntimeError)) from None
    click.echo(summary.markdown, nl=False)
    if summary.report is not None:
        click.echo(f"report: {summary.report}")


@main.command()
@DEMO_OPTIONS
@click.pass_context
def demo(ctx, **o) -> None:
    """The whole method on the built-in objects, in minutes, with pictures.

    Renders, trains within the time budget, exports, and estimates poses in held-out colour
    views with known poses; prints the paper's table beside the template and random
    baselines and writes an HTML report with overlays and the loss plot. A rerun reuses the
    cache and the model.
    """
    from rgb2cad.pipeline.demo import DemoConfig, DemoError, run_demo
    from rgb2cad.pipeline.render import RenderConfig

    config = DemoConfig(minutes=o["minutes"], objects=tuple(o["objects"]),
                        backbone=o["backbone"], size=o["size"], rgbd_views=o["rgbd_views"],
                        test_views=o["test_views"],
                        render=RenderConfig(az_step_deg=o["az_step"], el_step_deg=o["el_step"],
                                            size=o["size"]))
    try:
        run_demo(o["out_dir"], config, progress=not ctx.obj["quiet"], echo=click.echo)
    except Exception as exc:
        raise click_error(exc, "demo", (DemoError,)) from None


if __name__ == "__main__":
    main()
