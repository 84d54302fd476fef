"""docs/cli.md, generated from the click commands (tests/test_docs.py keeps it in step):

    python -m rgb2cad.cli_docs > docs/cli.md
"""

from __future__ import annotations

import click


def cli_reference() -> str:
    from rgb2cad.cli import main

    lines = ["# Command-line reference", "",
             "Generated from the code by `python -m rgb2cad.cli_docs > docs/cli.md`; a test "
             "fails when it is out of date.", ""]
    # The group's context settings (-h as well as --help), as `rgb2cad` itself applies them:
    # click caches each command's help option from the first context that asks for it.
    settings = {**main.context_settings, "terminal_width": 100, "max_content_width": 100}
    ctx = click.Context(main, info_name="rgb2cad", **settings)
    lines += ["```", main.get_help(ctx), "```", ""]
    for name in main.list_commands(ctx):
        command = main.get_command(ctx, name)
        sub = click.Context(command, info_name=f"rgb2cad {name}", parent=ctx, **settings)
        lines += [f"## rgb2cad {name}", "", "```", command.get_help(sub), "```", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    print(cli_reference(), end="")
