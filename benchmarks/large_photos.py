"""Peak memory and time of `rgb2cad estimate` on photos from 640x480 to 100 Mpx.

    python benchmarks/large_photos.py --run real-bench/run --repo real-bench/repository.h5 \
        [--data ../shared/data/real/lmo-dev] [--out large-bench] [--sizes 0.3 24 100]

Two photos at each size (Mpx; 0.3 is 640x480), each estimated by `rgb2cad estimate` in a
process of its own (model and repository loading included), one after the other:
- `grey`: a plain grey PNG without a box (the object is located first: the case that once
  grew to 22 GB);
- `lmo`: the first LM-O dev photo resized to that size (JPEG), with its first instance's
  visible box and intrinsics scaled with it, and `--object` that instance's object.
Prints the peak resident memory (the process's ru_maxrss) and the wall time of each, and the
ratio of each to the 640x480 photo of its kind, side by side.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from rgb2cad.geometry.crop import scale_crop_matrix
from rgb2cad.pipeline.datasets import load_bop

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "lmo-dev"


def _side(mpx: float) -> tuple[int, int]:
    """(width, height) of a 4:3 photo of about `mpx` megapixels."""
    if mpx <= 0.31:
        return 640, 480
    width = int(round(np.sqrt(mpx * 1e6 * 4 / 3)))
    return width, width * 3 // 4


def _photos(data: Path, out: Path, mpx: float) -> list[tuple[str, Path, list[str]]]:
    """The grey and the LM-O photo at this size, with their estimate options."""
    width, height = _side(mpx)
    out.mkdir(parents=True, exist_ok=True)
    grey = out / f"grey_{width}x{height}.png"
    cv2.imwrite(str(grey), np.full((height, width, 3), 128, np.uint8))
    inst = load_bop(data)[0][0]
    photo = cv2.imread(str(inst.image))
    big = out / f"lmo_{width}x{height}.jpg"
    cv2.imwrite(str(big), cv2.resize(photo, (width, height), interpolation=cv2.INTER_CUBIC),
                [cv2.IMWRITE_JPEG_QUALITY, 95])
    big_from_photo = scale_crop_matrix(0.0, 0.0, photo.shape[1], width)  # K travels with it
    K = big_from_photo @ inst.K
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    x0, y0, x1, y1 = inst.bbox
    (bx0, bx1), (by0, by1), _ = big_from_photo @ np.array([[x0, x1], [y0, y1], [1.0, 1.0]])
    box = [bx0, by0, bx1, by1]
    return [("grey", grey, ["--K", f"{fx},{fy},{cx},{cy}"]),
            ("lmo", big, ["--K", f"{fx},{fy},{cx},{cy}", "--bbox", ",".join(map(str, box)),
                          "--object", inst.object_id])]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--repo", type=Path, required=True)
    parser.add_argument("--data", type=Path, default=SHARED)
    parser.add_argument("--out", type=Path, default=Path("large-bench"))
    parser.add_argument("--sizes", type=float, nargs="+", default=[0.3, 24, 100])
    args = parser.parse_args()
    rows, base = [], {}
    for mpx in args.sizes:
        for kind, photo, options in _photos(args.data, args.out, mpx):
            peak, seconds, answer = _run_measured(photo, options, args.run, args.repo)
            base.setdefault(kind, (peak, seconds))
            record = json.loads(answer) if answer.startswith("{") else {}
            told = ("pose" if record.get("ok") else record.get("reason", answer))[:60]
            rows.append((kind, photo.name, peak, seconds, peak / base[kind][0],
                         seconds / base[kind][1], told))
            photo.unlink()
    print("| photo | size | peak memory | time | memory ratio | time ratio | answer |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for kind, name, peak, seconds, peak_ratio, time_ratio, answer in rows:
        print(f"| {kind} | {name.split('_', 1)[1].rsplit('.', 1)[0]} | {peak:.0f} MB | "
              f"{seconds:.1f} s | {peak_ratio:.2f}x | {time_ratio:.2f}x | {answer} |")


def _run_measured(photo: Path, options: list[str], run: Path, repo: Path):
    """(peak resident memory of the estimate process in MB, its wall seconds, the record it
    printed or its last error line)."""
    start = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "rgb2cad.cli", "-q", "estimate", str(photo),
                             "--repo", str(repo), "--model", str(run), *options],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    seconds = time.perf_counter() - start
    out, err = proc.stdout.read(), proc.stderr.read()
    lines = (out.strip() or err.strip()).splitlines()
    answer = lines[-1] if lines else f"exit status {status}"
    return usage.ru_maxrss / 1024, seconds, answer


if __name__ == "__main__":
    main()
