"""Module boundaries the brief sets: one module imports bpy; estimation runs without it."""

import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "rgb2cad"


def test_only_the_blender_worker_imports_bpy():
    importers = sorted(p.relative_to(PACKAGE).as_posix() for p in PACKAGE.rglob("*.py")
                       if "import bpy" in p.read_text())
    assert importers == ["pipeline/blender_worker.py"]


def test_estimation_and_evaluation_do_not_load_blender():
    code = ("import sys\n"
            "import rgb2cad.cli, rgb2cad.pipeline.estimate, rgb2cad.pipeline.evaluate\n"
            "import rgb2cad.pipeline.export, rgb2cad.pipeline.blender_worker\n"
            "assert 'bpy' not in sys.modules, 'bpy was imported'\n")
    subprocess.run([sys.executable, "-c", code], check=True)
