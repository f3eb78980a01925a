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


def add_no_reprojection(parser: argparse.ArgumentParser) -> None:
    """``--no-reprojection`` (read back by :func:`option_dict`)."""
    parser.add_argument("--no-reprojection", action="store_true",
                        help="photometric term only in the joint optimisation (the paper's ablation); the same as "
                             "--option reprojection=false, for the refining methods")


def option_dict(args: argparse.Namespace) -> dict[str, str]:
    """``--option KEY=VALUE`` pairs as a dict, with ``--no-reprojection`` (where the
    subcommand has it) as ``reprojection=false``; ConfigError when both say otherwise."""
    from nerfels.errors import ConfigError

    options = dict(args.option)
    if getattr(args, "no_reprojection", False):
        if options.get("reprojection", "false").strip().lower() not in ("0", "false", "no", "off"):
            raise ConfigError(f"--no-reprojection contradicts --option reprojection={options['reprojection']}")
        options["reprojection"] = "false"
    return options
