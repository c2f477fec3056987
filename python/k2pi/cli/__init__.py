"""The ``k2pi`` command line. One module per sub-command, each with ``add_parser`` and ``run``."""

from __future__ import annotations

import argparse
import importlib
import sys

from k2pi.errors import K2piError

# Sub-command name -> module under k2pi.cli (imported lazily: heavy extras load only when used).
COMMANDS: dict[str, str] = {
    "dump-config": "dump_config",
    "onboard": "onboard",
    "serve": "serve",
    "record": "record",
    "simulate": "simulate",
    "image": "image",
    "eval": "eval",
    "process": "process",
    "demo": "demo",
    "live": "live",
}


def build_parser() -> argparse.ArgumentParser:
    from k2pi import __version__

    parser = argparse.ArgumentParser(
        prog="k2pi", description="Localization and mapping with a rotating FMCW ground radar."
    )
    parser.add_argument("--version", action="version", version=f"k2pi {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module in COMMANDS.items():
        mod = importlib.import_module(f"k2pi.cli.{module}")
        p = mod.add_parser(sub, name)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except K2piError as exc:
        print(f"k2pi {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # Ctrl-C outside a command's own stop handling (cli/_interrupt.py), e.g. while it
        # starts or after it has closed its files: the conventional status, no traceback.
        print(f"k2pi {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
