"""``k2pi dump-config``: print the default configuration (or a profile's) as TOML."""

from __future__ import annotations

import argparse

from k2pi.config import load_radar_config


def add_parser(sub: argparse._SubParsersAction, name: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help="print the configuration as documented TOML")
    p.add_argument("--config", help="a TOML file to load, validate and print back")
    return p


def run(args: argparse.Namespace) -> int:
    cfg = load_radar_config(args.config)
    print(cfg.to_toml(), end="")
    return 0
