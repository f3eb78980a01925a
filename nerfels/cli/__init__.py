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
import contextlib
import errno
import importlib
import os
import pkgutil
import signal
import sys
from importlib.metadata import entry_points
from types import ModuleType

from nerfels._version import __version__
from nerfels.cli._signals import interrupt_on_signals, interrupted, silence_stdout, stdout_closed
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


class OneLineParser(argparse.ArgumentParser):
    """argparse with a usage error in one line naming the command (``nerfels eval: error:
    argument --workers: invalid int value: 'abc' (see `nerfels eval --help`)``), exit 2,
    instead of the usage block and the error under it; an invalid choice (a command, a
    ``--preset``) names its near miss (``nerfels.errors.did_you_mean``)."""

    def error(self, message: str):
        import re

        from nerfels.errors import did_you_mean

        m = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)$", message)
        if m is not None:
            # 'a', 'b' (Python 3.11); newer versions drop the quotes: a, b
            names = re.findall(r"'([^']*)'", m.group(2)) or m.group(2).split(", ")
            message += did_you_mean(m.group(1), names)
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


class CommandParser(OneLineParser):
    """The ``nerfels`` parser: an argument no command takes is the command's usage error
    (argparse's own parser would report it as ``nerfels: error: unrecognized arguments``)."""

    commands: dict[str, argparse.ArgumentParser]

    def parse_args(self, args=None, namespace=None):
        ns, extra = self.parse_known_args(args, namespace)
        if extra:
            self.commands.get(getattr(ns, "command", None), self).error(f"unrecognized arguments: {' '.join(extra)}")
        return ns


def build_parser() -> argparse.ArgumentParser:
    parser = CommandParser(
        prog="nerfels",
        description="Camera pose estimation with Nerfels, and tools to see why a pose moved.",
        epilog="Run `nerfels COMMAND --help` for a command's options and examples.",
    )
    parser.add_argument("--version", action="version", version=f"nerfels {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    parser.commands = {}
    for mod in _command_modules():
        p = sub.add_parser(
            mod.NAME,
            help=mod.HELP,
            description=mod.HELP,
            epilog=getattr(mod, "EPILOG", None),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        mod.add_arguments(p)
        # kept(args) -> str, optional: what an interrupted run of the command kept (``main``)
        p.set_defaults(_run=mod.run, _kept=getattr(mod, "kept", None))
        parser.commands[mod.NAME] = p
    return parser


# What a user fixes on their side: a full or read-only disk, a path that is a file where a
# folder is needed or the reverse, a missing or forbidden path.
_FILE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EISDIR, errno.ENOTDIR,
                errno.EEXIST, errno.ENOENT, errno.ENAMETOOLONG}


def _atomic_target(path) -> str:
    """The path the user gave for ``nerfels.atomic``'s temporary ``DIR/.NAME.XXXXXXXX.tmp``
    (``DIR/NAME``: what an error should name); any other path as it is."""
    import re

    p = os.fspath(path) if isinstance(path, (str, os.PathLike)) else str(path)
    head, sep, name = p.rpartition(os.sep)
    # nerfels.atomic: .NAME.<8 of mkstemp>.tmp; the rerun sink: .NAME.<pid>.<8 hex>.tmp;
    # mining's .NAME.tmp-<pid>; synth's folder .NAME.partial-<8 of mkdtemp>
    m = (re.fullmatch(r"\.(.+?)(?:\.\d+)?\.[A-Za-z0-9_]{8}\.tmp", name)
         or re.fullmatch(r"\.(.+)\.(?:tmp-\d+|partial-[A-Za-z0-9_]{8})", name))
    return f"{head}{sep}{m.group(1)}" if m else p


def file_problem(exc: OSError, output: str | os.PathLike | None = None) -> str | None:
    """The one-line message of an ``OSError`` about a path the user gave (a full or
    read-only disk, a file where a folder is needed, ...), or None for any other.
    ``output``: what to name when the error names no file (a write that filled the
    disk): the command's ``--out``."""
    if exc.errno not in _FILE_ERRNOS:  # EPIPE among the others: a closed stdout is handled apart
        return None
    # os.replace(tmp, target) names both: the target is the path the user gave
    where = (exc.filename2 if exc.filename2 is not None else exc.filename if exc.filename is not None
             else output if output is not None else "output")
    where = _atomic_target(where)
    hint = " (disk full)" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else ""
    return f"{where}: {exc.strerror or type(exc).__name__}{hint}"


def main(argv: list[str] | None = None) -> int:
    """Run ``nerfels ARGV``; returns the exit status.

    0 success, 1 a ``NerfelsError`` (printed as one line, no traceback), 2 usage; a run
    ended by Ctrl-C, SIGTERM or SIGHUP returns 128 + the signal number (130, 143, 129)
    after the same cleanup (checkpoint, saved results: ``_signals``), and a closed
    stdout (``nerfels solve ... | head -1``) ends quietly with 141, as SIGPIPE would.
    An interrupted run says so in one line on stderr that also says what it kept
    (:func:`kept_text`), also when the command caught the interrupt and returned (the
    viewer's server, which Ctrl-C closes): its status is then 128 + the signal too.
    """
    command = "nerfels"
    args = None
    with interrupt_on_signals(ctrl_c=True) as received:
        try:
            parser = build_parser()
            args = parser.parse_args(argv)
            args._written = []  # what the command has written whole so far (kept_text)
            if not getattr(args, "_run", None):
                parser.print_help()
                return 2
            command = f"nerfels {args.command}"
            try:
                status = int(args._run(args) or 0)
            except NerfelsError as exc:
                # Errors we raise on purpose already name the file/field: no traceback.
                print(f"{command}: error: {exc}", file=sys.stderr)
                status = 1
            except OSError as exc:
                out = getattr(args, "out", None)
                problem = file_problem(exc, out if isinstance(out, (str, os.PathLike)) else None)
                if problem is None:
                    raise  # not a file the user named (or a closed stdout, below): a bug to see
                print(f"{command}: error: {problem}", file=sys.stderr)
                status = 1
            sys.stdout.flush()  # a closed pipe raises here, where it is handled, not at exit
        except KeyboardInterrupt as exc:
            signum = getattr(exc, "signum", signal.SIGINT)  # Terminated says which signal
            print(f"{command}: {interrupted(signum)}; {kept_text(args)}", file=sys.stderr)
            return 128 + signum
        except BrokenPipeError:
            if not stdout_closed():
                raise  # some other pipe: a bug to see, not a reader that went away
            silence_stdout()
            return 128 + signal.SIGPIPE
    if received:
        # A command that stops early on an interrupt and returns (the viewer's server).
        print(f"{command}: {interrupted(received[0])}; {kept_text(args)}", file=sys.stderr)
        return 128 + received[0]
    return status


def kept_text(args: argparse.Namespace | None) -> str:
    """What an interrupted command kept, for the one line ``main`` prints: the command
    module's ``kept(args)`` where it has one (a run that saves its work as it goes:
    ``eval``'s finished pairs, ``train``'s checkpoint), else the files it had written
    whole (``args._written``, which a command appends to after each write), else "nothing
    written" (every output is written whole or not at all, ``nerfels.atomic``: an existing
    one is untouched)."""
    if args is None:
        return "nothing written"
    kept = getattr(args, "_kept", None)
    if kept is not None:
        try:
            text = kept(args)
        except Exception as exc:  # the line must be printed whatever state the run was left in
            text = f"(what was kept could not be read: {exc})"
        if text:
            return text
    written = [str(p) for p in getattr(args, "_written", None) or ()]
    return f"kept {', '.join(written)}" if written else "nothing written"


def console() -> None:
    """The ``nerfels`` console script (and ``python -m nerfels.cli``): exits with
    ``main``'s status.  A run ended by a signal (128 + SIGINT, SIGTERM or SIGHUP) has
    saved its work and said so by the time ``main`` returns; it then skips the
    interpreter's finalisation, which costs about 0.6-1.0 CPU s with torch imported
    (4-6 s wall under a load of 18 on 2 cores: issue 24's "stops within a second"),
    after running the ``atexit`` handlers (logging, multiprocessing's child joins,
    rerun's flush) and flushing stdout and stderr.  glibc's allocator keeps up to 256 MiB of
    freed heap instead of returning it to the kernel after every render (``_allocator``)."""
    from nerfels.cli._allocator import tune_allocator

    tune_allocator()
    status = main()
    if status in {128 + s for s in _STOP_SIGNALS} or _SKIP_FINALISATION:
        import atexit

        atexit._run_exitfuncs()
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os._exit(status)
    sys.exit(status)


_SKIP_FINALISATION = False


def skip_finalisation() -> None:
    """Ask ``console`` to end without the interpreter's finalisation (as after a stop
    signal): a library thread that cannot be joined (rerun's file writer wedged by a
    full disk) would otherwise hang the exit."""
    global _SKIP_FINALISATION
    _SKIP_FINALISATION = True


_STOP_SIGNALS = tuple(int(s) for s in (signal.SIGINT, getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None))
                      if s is not None)


if __name__ == "__main__":  # pragma: no cover
    console()
