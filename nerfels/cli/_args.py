"""Argument helpers shared by several subcommands (not a subcommand: the leading
underscore keeps it out of discovery)."""

from __future__ import annotations

import argparse


def parse_option(text: str) -> tuple[str, str]:
    """argparse ``type=`` for ``--option KEY=VALUE``."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, found {text!r}")
    return key.strip(), value.strip()
