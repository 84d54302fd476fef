"""The documentation cannot drift from the code."""

from pathlib import Path

from rgb2cad.cli_docs import cli_reference

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_cli_reference_is_up_to_date():
    assert (DOCS / "cli.md").read_text() == cli_reference(), \
        "docs/cli.md is stale: run `python -m rgb2cad.cli_docs > docs/cli.md`"


def test_the_command_lines_estimate_defaults_are_the_configs():
    """estimate's and evaluate's options left alone give EstimateConfig's defaults (the
    options repeat them for --help)."""
    from rgb2cad.cli import main
    from rgb2cad.cli_configs import estimate_config
    from rgb2cad.pipeline.estimate import EstimateConfig

    for command in ("estimate", "evaluate"):
        defaults = {p.name: p.default for p in main.commands[command].params}
        assert estimate_config(defaults) == EstimateConfig(), command


def test_every_module_named_in_the_method_page_exists():
    import importlib
    import re

    text = (DOCS / "method.md").read_text()
    modules = set(re.findall(r"`(rgb2cad(?:\.\w+)+)`", text))
    assert modules
    for name in modules:
        try:
            importlib.import_module(name)
        except ModuleNotFoundError:  # a function or class inside a module
            module, _, attr = name.rpartition(".")
            assert hasattr(importlib.import_module(module), attr), name
