"""Write the CLI reference (``docs/cli.md``) from the parsers, so it cannot go stale::

    python -m calharp.cli.docgen > docs/cli.md

Every command of :data:`calharp.cli.COMMANDS` in order: its manual and its options, as
``calharp COMMAND --help`` prints them at a fixed width of 100 columns.
"""

from __future__ import annotations

import argparse
import functools

from . import COMMANDS, build_parser

WIDTH = 100
#: argparse lays help out differently across Python versions: the committed file is generated
#: with this one (the test that it is up to date runs there).
REFERENCE_PYTHON = (3, 11)


def _fixed_width(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = functools.partial(argparse.RawDescriptionHelpFormatter,
                                               width=WIDTH, max_help_position=30)


def generate() -> str:
    """The Markdown text of the CLI reference."""
    parser = build_parser(full=True)
    _fixed_width(parser)
    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    out = ["# Command-line reference", "",
           "Generated from the parsers by `python -m calharp.cli.docgen > docs/cli.md` (a test "
           "checks that this file matches); do not edit by hand.", "",
           "```text", parser.format_help().rstrip(), "```", ""]
    for name in COMMANDS:
        p = subs.choices[name]
        _fixed_width(p)
        out += [f"## calharp {name}", "", "```text", p.format_help().rstrip(), "```", ""]
    return "\n".join(out)


def main() -> int:
    print(generate(), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
