"""Blender worker process: the one module that imports bpy.

Run as `python -m rgb2cad.worker.blender JOB_DIR` (worker.protocol). JOB_DIR holds `job.json` and
the mesh arrays `mesh.npz` written by `rgb2cad.pipeline.render.jobs`; the worker renders one
multilayer EXR per view into JOB_DIR/exr and writes JOB_DIR/result.json last. It prints
`RGB2CAD_VIEW i` on stdout after each view; everything Blender itself prints goes to /dev/null
so that the parent can read progress from the pipe.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np

from rgb2cad.geometry.camera import opencv_from_blender_camera
from rgb2cad.processes import die_with_parent
from rgb2cad.worker.protocol import PROGRESS_PREFIX, WORKER_MODULE


def _build_mesh(bpy, vertices: np.ndarray, faces: np.ndarray):
    """A Blender mesh from arrays, keeping the CAD file's own coordinates.

    foreach_set keeps a 1M-face mesh to a second or two where from_pydata takes much longer.
    """
    mesh = bpy.data.meshes.new("cad")
    mesh.vertices.add(len(vertices))
    mesh.vertices.foreach_set("co", vertices.astype(np.float32).ravel())
    mesh.loops.add(faces.size)
    mesh.loops.foreach_set("vertex_index", faces.astype(np.int32).ravel())
    mesh.polygons.add(len(faces))
    mesh.polygons.foreach_set("loop_start", np.arange(0, faces.size, 3, dtype=np.int32))
    mesh.update()
    return mesh


def _set_intrinsics(cam_data, K: np.ndarray, size: int) -> None:
    """Lens and shift of a square `size` image for OpenCV intrinsics K (square pixels).

    With a horizontal sensor fit, f_px = lens / sensor_width * W; a shift of s (in units of
    the image width) moves the principal point by -s * W in x and +s * W in y (y down), and
    Blender's centre W / 2 is OpenCV's (W - 1) / 2.
    """
    cam_data.lens = float(K[0, 0]) * cam_data.sensor_width / size
    cam_data.shift_x = ((size - 1) / 2 - float(K[0, 2])) / size
    cam_data.shift_y = (float(K[1, 2]) - (size - 1) / 2) / size


def _setup_scene(bpy, job: dict):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    size = int(job["size"])
    K = np.asarray(job["K"])
    render = scene.render
    render.engine = "CYCLES"
    render.resolution_x = size
    render.resolution_y = size
    render.resolution_percentage = 100
    render.use_persistent_data = True  # keeps the BVH between views of one object
    render.use_compositing = False
    render.use_sequencer = False
    render.threads_mode = "FIXED" if job.get("threads") else "AUTO"
    if job.get("threads"):
        render.threads = int(job["threads"])
    colour = job.get("kind") == "rgbd"
    cycles = scene.cycles
    cycles.device = "CPU"
    cycles.samples = int(job.get("samples", 1)) if colour else 1
    cycles.use_adaptive_sampling = False
    cycles.use_denoising = False
    cycles.max_bounces = 4 if colour else 0
    # Depth: a near-zero pixel filter puts the single sample at the pixel centre, so depth is
    # the surface hit by the ray through (j + 0.5, i + 0.5) and edges are not smeared. Colour
    # keeps Blender's anti-aliasing filter.
    cycles.filter_width = 1.5 if colour else 0.01
    cycles.seed = 0
    view_layer = scene.view_layers[0]
    view_layer.use_pass_z = True
    view_layer.use_pass_object_index = colour
    # Depth only: without the colour pass the EXR is a fifth of the size to write and read.
    view_layer.use_pass_combined = colour
    if colour:
        scene.view_settings.view_transform = "Standard"  # plain sRGB, applied by the packer
    image = render.image_settings
    image.media_type = "MULTI_LAYER_IMAGE"
    image.file_format = "OPEN_EXR_MULTILAYER"
    image.color_depth = "32"
    image.exr_codec = job.get("exr_codec", "NONE")

    cam_data = bpy.data.cameras.new("camera")
    cam_data.type = "PERSP"
    cam_data.sensor_fit = "HORIZONTAL"
    cam_data.sensor_width = 36.0
    _set_intrinsics(cam_data, K, size)
    cam_data.clip_start, cam_data.clip_end = (float(c) for c in job["clip"])
    camera = bpy.data.objects.new("camera", cam_data)
    scene.collection.objects.link(camera)
    scene.camera = camera
    return scene, camera


def _load_job(bpy, job_dir: Path):
    """The scene of a job: camera, settings, the mesh and, for colour views, the lights,
    materials and clutter each view sets; returns (job, scene, camera, appearance or None)."""
    job = json.loads((job_dir / "job.json").read_text())
    scene, camera = _setup_scene(bpy, job)
    arrays = np.load(job_dir / "mesh.npz")
    mesh = _build_mesh(bpy, arrays["vertices"], arrays["faces"])
    cad_object = bpy.data.objects.new("cad", mesh)
    scene.collection.objects.link(cad_object)
    appearance = (_setup_appearance(bpy, scene, cad_object, job)
                  if job.get("kind") == "rgbd" else None)
    return job, scene, camera, appearance


def _render_views(bpy, scene, camera, appearance: dict | None, job: dict, exr_dir: Path,
                  on_view) -> list[np.ndarray]:
    """Render every view of the job to EXR; returns Blender's camera matrices (4, 4)."""
    from mathutils import Matrix

    # The flip between OpenCV and Blender camera frames is its own inverse.
    world_from_cam_gl = opencv_from_blender_camera(np.asarray(job["world_from_cam_cv"]))
    exr_dir.mkdir(exist_ok=True)
    rendered = []
    per_view_K = job.get("per_view_K")
    for i, pose in enumerate(world_from_cam_gl):
        if appearance is not None:
            _apply_view_look(appearance, job["views"][i])
        if per_view_K is not None:
            _set_intrinsics(camera.data, np.asarray(per_view_K[i]), int(job["size"]))
        camera.matrix_world = Matrix(pose.tolist())
        bpy.context.view_layer.update()
        rendered.append(np.array(camera.matrix_world))
        scene.render.filepath = str(exr_dir / f"view_{i:05d}.exr")
        bpy.ops.render.render(write_still=True)
        on_view(i)
    return rendered


def _noise_material(bpy, name: str):
    """Principled BSDF whose base colour mixes two colours by a noise texture; returns the
    material and the nodes that each view sets."""
    mat = bpy.data.materials.new(name)
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = nodes["Principled BSDF"]
    noise = nodes.new("ShaderNodeTexNoise")
    mix = nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    links.new(noise.outputs["Fac"], mix.inputs["Factor"])
    links.new(mix.outputs["Result"], bsdf.inputs["Base Color"])
    return mat, {"bsdf": bsdf, "noise": noise, "mix": mix}


def _set_material(nodes: dict, look: dict) -> None:
    nodes["mix"].inputs["A"].default_value = (*look["colors"][0], 1.0)
    nodes["mix"].inputs["B"].default_value = (*look["colors"][1], 1.0)
    nodes["noise"].inputs["Scale"].default_value = look["noise_scale"]
    nodes["bsdf"].inputs["Roughness"].default_value = look["roughness"]
    nodes["bsdf"].inputs["Metallic"].default_value = look["metallic"]


def _setup_appearance(bpy, scene, cad_object, job: dict) -> dict:
    """Materials, lights, world and clutter objects whose settings each view changes."""
    cad_object.pass_index = 1  # the object mask is where the index pass is 1
    mat, mat_nodes = _noise_material(bpy, "cad")
    cad_object.data.materials.append(mat)
    world = bpy.data.worlds.new("world")
    scene.world = world
    background = world.node_tree.nodes["Background"]
    lights = []
    for i in range(len(job["views"][0]["lights"])):
        light = bpy.data.objects.new(f"light{i}", bpy.data.lights.new(f"light{i}", "POINT"))
        scene.collection.objects.link(light)
        lights.append(light)
    clutter = []
    shapes = ("primitive_cube_add", "primitive_uv_sphere_add", "primitive_cylinder_add",
              "primitive_torus_add", "primitive_cone_add")
    for i in range(len(job["views"][0]["clutter"])):
        getattr(bpy.ops.mesh, shapes[i % len(shapes)])()
        obj = bpy.context.active_object
        obj.name = f"clutter{i}"
        cmat, cnodes = _noise_material(bpy, f"clutter{i}")
        obj.data.materials.append(cmat)
        clutter.append((obj, cnodes))
    return {"material": mat_nodes, "background": background, "lights": lights,
            "clutter": clutter}


def _apply_view_look(scene_parts: dict, look: dict) -> None:
    _set_material(scene_parts["material"], look["object"])
    scene_parts["background"].inputs["Color"].default_value = (*look["world_color"], 1.0)
    scene_parts["background"].inputs["Strength"].default_value = look["world_strength"]
    for light, spec in zip(scene_parts["lights"], look["lights"], strict=True):
        light.location = spec["location"]
        light.data.energy = spec["energy"]
        light.data.color = spec["color"]
        light.data.shadow_soft_size = spec["radius"]
    for (obj, nodes), spec in zip(scene_parts["clutter"], look["clutter"], strict=True):
        obj.hide_render = not spec["visible"]
        obj.location = spec["location"]
        obj.rotation_euler = spec["rotation"]
        obj.scale = spec["scale"]
        _set_material(nodes, spec)


def _silence_stdout():
    """Keep a handle on the real stdout for our own lines, then send Blender's prints away."""
    out = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
    return out


def main(job_dir: Path) -> int:
    die_with_parent()
    import bpy

    progress = _silence_stdout()
    job, scene, camera, appearance = _load_job(bpy, job_dir)
    rendered = _render_views(bpy, scene, camera, appearance, job, job_dir / "exr",
                             lambda i: progress.write(f"{PROGRESS_PREFIX} {i}\n"))
    result = {
        "blender_version": bpy.app.version_string,
        "world_from_cam_blender": np.stack(rendered).tolist(),
    }
    tmp = job_dir / "result.json.tmp"
    tmp.write_text(json.dumps(result))
    tmp.rename(job_dir / "result.json")
    progress.close()
    return 0


def bare_loop(job_dir: Path) -> int:
    """Benchmark baseline: time only the render loop of a job (no packing, no processes)."""
    import time

    import bpy

    out = _silence_stdout()
    job, scene, camera, appearance = _load_job(bpy, job_dir)
    start = time.perf_counter()
    _render_views(bpy, scene, camera, appearance, job, job_dir / "exr", lambda i: None)
    out.write(f"BARE_LOOP_SECONDS {time.perf_counter() - start}\n")
    out.close()
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--bare-loop":
        sys.exit(bare_loop(Path(sys.argv[2])))
    if len(sys.argv) != 2:
        sys.exit(f"usage: python -m {WORKER_MODULE} [--bare-loop] JOB_DIR")
    sys.exit(main(Path(sys.argv[1])))
