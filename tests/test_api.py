"""The Python API: docs/api.md's example runs as written, and the stages are importable
from rgb2cad itself without loading torch at import time."""

import re
import subprocess
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_the_api_page_example_runs(tmp_path, monkeypatch, capsys):
    code = re.findall(r"```python\n(.*?)```", (DOCS / "api.md").read_text(), flags=re.S)
    assert len(code) == 1
    monkeypatch.chdir(tmp_path)
    exec(compile(code[0], "docs/api.md", "exec"), {"__name__": "api_example"})
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 4 and lines[-1].startswith("trained 12 steps")
    assert all(" -> " in line for line in lines[:3])


def test_import_rgb2cad_is_cheap_and_exports_the_stages():
    code = ("import sys, rgb2cad\n"
            "assert 'torch' not in sys.modules and 'h5py' not in sys.modules\n"
            "for name in rgb2cad.__all__:\n"
            "    getattr(rgb2cad, name)\n")
    subprocess.run([sys.executable, "-c", code], check=True)
