"""``k2pi dump-config``: print the default configuration (or a file's, validated) as TOML:
the ``[radar]`` table (``k2pi.RadarConfig``) and the pipeline tables (``[range]``,
``[imaging]``, ``[matching]``, ``[frames]``, ``[ekf]``, ``[output]``; docs/pipeline.md)."""

from __future__ import annotations

import argparse

from k2pi.config import load_radar_config


def add_parser(sub: argparse._SubParsersAction, name: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help="print the configuration as documented TOML")
    p.add_argument("--config", help="a TOML file to load, validate and print back")
    return p


def run(args: argparse.Namespace) -> int:
    from k2pi.cli.process import load_pipeline_config

    cfg = load_radar_config(args.config if args.config and _has_radar(args.config) else None)
    print(cfg.to_toml(), end="")
    print()
    print(load_pipeline_config(args.config).to_toml(), end="")
    return 0


def _has_radar(path: str) -> bool:
    """Whether the file has a ``[radar]`` table (a pipeline-only file uses the default radar)."""
    import tomllib

    from k2pi.errors import InvalidInputError

    try:
        with open(path, "rb") as fh:
            return "radar" in tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise InvalidInputError(f"cannot read configuration file {path}: {exc}") from exc
