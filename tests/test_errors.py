"""Unexpected errors reach the user as one line naming the stage and the fix."""

from click.testing import CliRunner

from rgb2cad.cli import main as cli
from rgb2cad.errors import describe_unexpected


def test_an_import_error_names_the_install_as_the_fix_in_one_line():
    line = describe_unexpected(ImportError("scipy 0.16+ is required\nfor linear algebra"),
                               "photo.png")
    assert line.startswith("photo.png: unexpected ImportError: scipy 0.16+ is required for")
    assert "\n" not in line and "fix: a package this environment lacks: `pip install -e .`" in line
    assert describe_unexpected(KeyError("k")) == "unexpected KeyError: 'k'"
    assert "fix: out of memory" in describe_unexpected(MemoryError())


def test_a_demo_stage_that_fails_says_which_in_one_line_without_a_traceback(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    result = CliRunner().invoke(cli, ["-q", "demo", "--out", str(blocker / "demo"),
                                      "--objects", "mug", "--backbone", "tiny", "--size", "32"])
    assert result.exit_code == 1
    error = result.output.strip().splitlines()
    assert len(error) == 2 and error[0].startswith("[1/5] rendering")  # the stage's own line
    assert error[1].startswith("Error: demo stage 1/5 (rendering) failed: unexpected "
                               "NotADirectoryError")
    assert "fix: check the free disk space and the permissions" in error[1]
    assert "Traceback" not in result.output
