"""The ``nerfels`` console script: the only place in the project that parses argv.

Each subcommand lives in its own module of this package and defines

    NAME: str                       # the subcommand, e.g. "info"
    HELP: str                       # one line for ``nerfels --help``
    EPILOG: str                     # examples shown by ``nerfels NAME --help``
    def add_arguments(parser): ...  # argparse arguments
    def run(args) -> int: ...       # exit status

Modules are discovered by name, so adding a subcommand touches no other file.
Heavy imports (torch, OpenCV, ...) happen inside ``run`` so ``--help`` stays fast.

Other installed packages add subcommands through the ``nerfels.commands`` entry-point
group (a module with the same four names), and observers through ``nerfels.observers``
(a factory ``(path) -> Observer``): that is how ``nerfels_viz`` contributes
``nerfels record`` and ``nerfels solve --record`` without the core depending on it.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from importlib.metadata import entry_points
from types import ModuleType

from nerfels import __version__
from nerfels.errors import NerfelsError


def _command_modules() -> list[ModuleType]:
    mods = []
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(mod, "NAME") and hasattr(mod, "run"):
            mods.append(mod)
    names = {m.NAME for m in mods}
    for ep in sorted(entry_points(group="nerfels.commands"), key=lambda e: e.name):
        try:
            mod = ep.load()
        except Exception as exc:  # a broken plugin must not take the core commands down with it
            print(f"nerfels: warning: plugin command {ep.name!r} ({ep.value}) failed to load: {exc}", file=sys.stderr)
            continue
        if mod.NAME not in names:  # a plugin never shadows a core command
            mods.append(mod)
            names.add(mod.NAME)
    return mods


def plugin_observer(kind: str):
    """The observer factory an installed package registers as ``kind`` in the
    ``nerfels.observers`` entry-point group; NerfelsError naming what to install if none."""
    for ep in entry_points(group="nerfels.observers"):
        if ep.name == kind:
            return ep.load()
    raise NerfelsError(f"no {kind!r} observer is installed (it comes with nerfels_viz: "
                       f"pip install -e . in the nerfels repository)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nerfels",
        description="Camera pose estimation with Nerfels, and tools to see why a pose moved.",
        epilog="Run `nerfels COMMAND --help` for a command's options and examples.",
    )
    parser.add_argument("--version", action="version", version=f"nerfels {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in _command_modules():
        p = sub.add_parser(
            mod.NAME,
            help=mod.HELP,
            description=mod.HELP,
            epilog=getattr(mod, "EPILOG", None),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except NerfelsError as exc:
        # Errors we raise on purpose already name the file/field: no traceback.
        print(f"nerfels {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"nerfels {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
