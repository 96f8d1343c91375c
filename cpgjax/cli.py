"""``cpgjax`` command line: thin wrappers over library calls.

Each command group lives beside the library code it wraps and exposes
``register(subparsers)``; a registered parser sets ``func(args) -> int``.
Bad input raises ``InputError``: printed as one line, exit status 2.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from importlib import metadata

from cpgjax.errors import InputError

# Modules that add subcommands; each defines register(subparsers).
COMMAND_MODULES = (
    "cpgjax.commands",
    "cpgjax.basin.cli",
    "cpgjax.hardware.cli",
    "cpgjax.imitation.cli",
    "cpgjax.bench.cli",
    "cpgjax.network.cli",
    "cpgjax.rig.cli",
    "cpgjax.live.cli",
)


def _version() -> str:
    try:
        return metadata.version("cpgjax")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


class Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (what was wrong, where to look) and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}; see `{self.prog} --help`\n")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="cpgjax", description="Differentiable central pattern generators: learn, check and play rhythms.")
    parser.add_argument("--version", action="version", version=f"cpgjax {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except InputError as e:
        print(f"cpgjax: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        # A user's file or device the OS refused (full disk, permissions, a vanished folder): one line, not a traceback.
        where = f" ({e.filename!r})" if getattr(e, "filename", None) else ""
        print(f"cpgjax: error: {e.strerror or type(e).__name__}{where}; check the path, its permissions and free space", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cpgjax: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
