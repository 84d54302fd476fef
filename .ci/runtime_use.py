"""A short real use of rgb2cad, run in a virtual environment made by the README's first
install command alone (no test extra), so that a package the tests bring but the package
fails to declare fails CI as it fails a new user.

The demo at its smallest budget (render, train, export, evaluate), then `rgb2cad estimate`
on the real photo in ../shared (where it is present), with a box, without, and with a
detector's box and mask (`--detections`, which the shading needs), and the Python API
with the region agreement off (the scorers' other path); then every compiled kernel of
rgb2cad.geometry must have been compiled by them (numba's cache index in a folder of this
run's own), so that a kernel whose compilation needs a missing package cannot go
unnoticed.

Usage: python .ci/runtime_use.py WORK_DIR   (with the venv's python, `rgb2cad` on PATH)
"""

from __future__ import annotations

import importlib
import json
import os
import pkgutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PHOTO_SET = REPO.parent / "shared" / "data" / "real" / "ycbv"


def run(args: list[str], env: dict, ok_codes=(0,)) -> str:
    """stdout of `rgb2cad ARGS`; exits with its stderr's tail where it fails."""
    print("$ rgb2cad " + " ".join(args), flush=True)
    done = subprocess.run(["rgb2cad", *args], env=env, capture_output=True, text=True)
    if done.returncode not in ok_codes:
        print(done.stdout[-3000:], done.stderr[-3000:], sep="\n")
        sys.exit(f"runtime use: `rgb2cad {args[1]}` exited {done.returncode}")
    return done.stdout


# The README's Python API on a photo, with the region agreement off: the edge scorer then
# draws its silhouettes in Python (scoring.fit_raster), which the defaults never do.
API_USE = """
import json, sys
from pathlib import Path
import numpy as np
from rgb2cad import Estimator
from rgb2cad.images import read_image
from rgb2cad.pipeline.estimate import EstimateConfig
run, repo, views = sys.argv[1:4]
view = json.loads((Path(views) / "views.json").read_text())[0]
config = EstimateConfig().replace(region__power=0.0)
rgb = read_image(Path(views) / view["image"])
K = np.array(view["cam_K"]).reshape(3, 3)
result = Estimator.load(run, repo, config).estimate(rgb, K, view["bbox"])
print("api:", view["image"], result.object_id, result.ok)
"""


def box_rle(height: int, width: int, x0: int, y0: int, x1: int, y1: int) -> dict:
    """The COCO run-length encoding (compressed string, as detectors write it) of the mask
    (height, width) that is 1 on [y0, y1) x [x0, x1), by pycocotools (a run-time
    dependency)."""
    import numpy as np
    from pycocotools import mask as coco_mask

    mask = np.zeros((height, width), np.uint8)
    mask[y0:y1, x0:x1] = 1
    rle = coco_mask.encode(np.asfortranarray(mask))
    return {"counts": rle["counts"].decode(), "size": [height, width]}


def compiled_kernels() -> list[str]:
    """'module.function-line' of every numba function defined in rgb2cad.geometry."""
    from numba.core.dispatcher import Dispatcher

    import rgb2cad.geometry as geometry

    names = []
    for info in pkgutil.iter_modules(geometry.__path__):
        module = importlib.import_module(f"rgb2cad.geometry.{info.name}")
        for obj in vars(module).values():
            # An inline="always" function is compiled into its callers only.
            if (isinstance(obj, Dispatcher) and obj.py_func.__module__ == module.__name__
                    and obj.targetoptions.get("inline") != "always"):
                code = obj.py_func.__code__
                names.append(f"{info.name}.{code.co_name}-{code.co_firstlineno}")
    return sorted(names)


def main(work: Path) -> None:
    work.mkdir(parents=True, exist_ok=True)
    cache = work / "numba"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    demo = work / "demo"
    table = run(["-q", "demo", "--out", str(demo), "--minutes", "1", "--objects", "chair",
                 "--objects", "mug", "--backbone", "tiny", "--size", "64", "--rgbd-views", "6",
                 "--test-views", "3", "--az-step", "45", "--el-step", "45"], env)
    if "| ours | overall |" not in table:
        sys.exit(f"runtime use: the demo printed no table:\n{table}")
    if PHOTO_SET.is_dir():
        camera = json.loads((PHOTO_SET / "test/000000/scene_camera.json").read_text())
        (work / "camera.json").write_text(json.dumps(next(iter(camera.values()))))
        photo = PHOTO_SET / "test/000000/rgb/000629.png"
        common = ["-q", "estimate", str(photo), "--repo", str(demo / "repository.h5"),
                  "--model", str(demo / "run"), "--camera", str(work / "camera.json")]
        # Exit 1 is a pose not found: the demo's objects are not in this photo.
        detections = work / "detections.json"
        detections.write_text(json.dumps([{
            "image": photo.name, "bbox": [200, 100, 240, 280], "score": 0.9,
            "segmentation": box_rle(480, 640, 200, 100, 440, 380)}]))
        for extra in (["--bbox", "200,100,440,380"], [], ["--detections", str(detections)]):
            line = run(common + extra, env, ok_codes=(0, 1)).strip().splitlines()[-1]
            result = json.loads(line)
            if "unexpected" in str(result.get("reason", "")):
                sys.exit(f"runtime use: estimate failed: {result['reason']}")
    else:
        print(f"runtime use: {PHOTO_SET} is absent; the real photo's estimate is skipped")
    print("$ python -c API_USE (a held-out view of the demo)", flush=True)
    subprocess.run([sys.executable, "-c", API_USE, str(demo / "run"),
                    str(demo / "repository.h5"), str(demo / "test_views")], env=env, check=True)
    indexed = {p.name.rsplit(".py3", 1)[0] for p in cache.rglob("*.nbi")}
    missing = [k for k in compiled_kernels() if k not in indexed]
    if missing:
        sys.exit("runtime use: these compiled kernels were never compiled by the use above "
                 f"(extend it so that it reaches them): {', '.join(missing)}")
    print(f"runtime use: ok, {len(indexed)} compiled kernels reached")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
