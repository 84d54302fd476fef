"""Options parsed into the stages' configs (the CLI's side of the frozen dataclasses)."""

from __future__ import annotations

import click


def floats(text: str, count: int | None = None, option: str = "") -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise click.BadParameter(f"expected comma-separated numbers, got {text!r}") from None
    if count is not None and len(values) != count:
        raise click.BadParameter(f"{option} takes {count} comma-separated numbers")
    return values


def box_option(text: str | None) -> tuple[float, ...] | None:
    """--bbox x0,y0,x1,y1 (None where not given); ClickException naming the form expected."""
    if not text:
        return None
    try:
        return floats(text, 4, "--bbox")
    except click.BadParameter:
        raise click.ClickException(f"--bbox {text!r}: expected four numbers x0,y0,x1,y1 "
                                   "in pixels") from None


def estimate_config(o: dict):
    """The EstimateConfig of estimate's and evaluate's shared options."""
    from rgb2cad.pipeline.estimate import EstimateConfig

    return EstimateConfig().replace(
        size=o["size"], matching__view_hypotheses=o["view_hypotheses"],
        verify__enabled=o["verify"], search__candidates=o["search_candidates"],
        edges__candidates=o["edge_candidates"], templates__candidates=o["template_candidates"],
        verify__min_score=o["min_score"], locate__enabled=o.get("locate", True))


def evaluate_config(o: dict):
    """The EvaluateConfig of evaluate's options."""
    from rgb2cad.pipeline.evaluate import METHODS, EvaluateConfig

    return EvaluateConfig(methods=tuple(o["methods"]) or METHODS, group_by=o["group_by"],
                          modality=o["modality"], estimate=estimate_config(o),
                          device=o["device"], min_visib=o["min_visib"], every=o["every"],
                          max_outside=o["max_outside"], workers=o["workers"], ray=o["ray"],
                          ray_cpus=o["ray_cpus"],
                          targets=o["targets"] and str(o["targets"]),
                          detections=o["detections"] and str(o["detections"]))


def render_settings(o: dict, progress: bool):
    """RenderConfig, RGBDConfig and RenderOptions of render's options; UsageError naming
    the bad one."""
    from rgb2cad.pipeline.render import RenderConfig, RenderOptions, RGBDConfig

    try:
        config = RenderConfig(az_step_deg=o["az_step"], el_step_deg=o["el_step"],
                              size=o["size"], fov_deg=o["fov_deg"], up_axis=o["up_axis"],
                              distance_factors=floats(o["distances"]))
        rgbd = RGBDConfig(views=o["rgbd_views"], size=o["size"], fov_deg=o["fov_deg"],
                          samples=o["rgbd_samples"], seed=o["rgbd_seed"], up_axis=o["up_axis"])
    except ValueError as exc:
        raise click.UsageError(str(exc)) from None
    options = RenderOptions(workers=o["workers"], timeout_s=o["timeout_s"],
                            keep_exr=o["keep_exr"], force=o["force"], progress=progress,
                            shard=o["shard"], ray=o["ray"], ray_cpus=o["ray_cpus"])
    return config, rgbd, options
