"""A shortened demo, end to end: render, train, export, estimate, table and report."""

import json

from rgb2cad.pipeline.demo import DemoConfig, run_demo
from rgb2cad.pipeline.estimate import EstimateConfig
from rgb2cad.pipeline.render.config import RenderConfig


def test_short_demo_end_to_end_and_rerun_reuses_everything(tmp_path):
    config = DemoConfig(minutes=1.0, objects=("chair", "mug"), backbone="tiny", size=64,
                        render=RenderConfig(az_step_deg=45, el_step_deg=45, size=64),
                        rgbd_views=6, test_views=3, rgbd_samples=2, batch=2, workers=0,
                        max_steps=30, reserve_s=20,
                        # The wiring is tested here, the default estimation elsewhere.
                        estimate=EstimateConfig().replace(templates__candidates=0,
                                                          edges__candidates=0))
    lines = []
    summary = run_demo(tmp_path, config, progress=False, echo=lines.append)
    assert set(summary.tables) == {"ours", "template", "random"}
    assert summary.tables["ours"]["overall"]["n"] >= 4
    table = "\n".join(lines)
    assert "| ours | overall |" in table and "| template | overall |" in table
    assert (tmp_path / "report" / "index.html").is_file()
    assert (tmp_path / "report" / "losses.png").is_file()
    assert json.loads((tmp_path / "evaluation" / "metrics.json").read_text()) == summary.tables
    steps = len((tmp_path / "run" / "log.jsonl").read_text().splitlines())
    lines.clear()
    run_demo(tmp_path, config, progress=False, echo=lines.append)
    assert any("reusing the trained model" in line for line in lines)
    assert len((tmp_path / "run" / "log.jsonl").read_text().splitlines()) == steps
