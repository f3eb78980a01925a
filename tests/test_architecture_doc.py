"""docs/architecture.md against the code: every module of ``nerfels/`` and ``nerfels_viz/`` is
named (its own row in "Packages" or "Modules", or by name in its package's row), every
command has its row in "Commands" with the module that defines it, and no row or dotted
name in the tables names a module or attribute that does not exist.  The last test makes
the checks fail on a page with a stale row, a missing module and a wrong name, so they are
not passing on a parser that reads nothing."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

from nerfels.cli import _command_modules

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "architecture.md"
PACKAGES = ("nerfels", "nerfels_viz")


def code_modules(root: Path = ROOT) -> list[str]:
    """Every module and package under ``nerfels/`` and ``nerfels_viz/``, dotted."""
    out = []
    for top in PACKAGES:
        for p in sorted((root / top).rglob("*.py")):
            if "__pycache__" in p.parts:
                continue
            parts = list(p.relative_to(root).with_suffix("").parts)
            out.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return out


def section_rows(text: str, title: str) -> list[list[str]]:
    """The cells of the table rows of section ``## title`` (header and rule skipped)."""
    body = text.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in body.splitlines() if line.startswith("| `")]
    return [[c.strip() for c in line.strip().strip("|").split(" | ")] for line in rows]


def _name(cell: str) -> str:
    m = re.fullmatch(r"`([^`]+)`", cell)
    assert m, f"a first cell should be one `name`, found {cell!r}"
    return m.group(1)


def _components(text: str) -> set[str]:
    return {w for span in re.findall(r"`([^`\n]+)`", text) for w in re.split(r"\W+", span) if w}


def _is_module(name: str, modules: set[str]) -> bool:
    return name in modules


def _resolves(dotted: str, base: str) -> bool:
    """``base.dotted`` is a module, or an attribute of the longest module prefix of it (one
    level deep: fields and methods of what it names are not followed)."""
    name, obj = base, importlib.import_module(base)
    for part in dotted.split("."):
        try:
            obj, name = importlib.import_module(f"{name}.{part}"), f"{name}.{part}"
            continue
        except ModuleNotFoundError as exc:
            if exc.name != f"{name}.{part}":
                raise
        if not hasattr(obj, part):
            return False
        obj = getattr(obj, part)
        if not isinstance(obj, type(importlib)):
            return True
        name = f"{name}.{part}"
    return True


def entry_point_groups() -> set[str]:
    """The entry-point groups of pyproject.toml (``nerfels.commands``, ...): names, not modules."""
    import tomllib

    return set(tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]["entry-points"])


def problems(text: str, modules: list[str], commands: dict[str, str]) -> list[str]:
    """What the page gets wrong about ``modules`` and ``commands`` (name -> defining module)."""
    known = set(modules)
    packages = {_name(r[0]): r for r in section_rows(text, "Packages")}
    own = {_name(r[0]): r for r in section_rows(text, "Modules")}
    listed = {_name(r[0]): r for r in section_rows(text, "Commands")}
    out = []
    for name in [*packages, *own]:
        if not _is_module(name, known):
            out.append(f"row {name}: no such module")
    out += [f"{name}: a row in both Packages and Modules" for name in set(packages) & set(own)]
    by_module = {}
    for name, row in listed.items():
        if not name.startswith("nerfels ") or name.split(" ", 1)[1] not in commands:
            out.append(f"command row {name}: no such command")
            continue
        by_module[_name(row[1])] = name
        if _name(row[1]) != commands[name.split(" ", 1)[1]]:
            out.append(f"command row {name}: defined in {commands[name.split(' ', 1)[1]]}, not {_name(row[1])}")
    out += [f"command {c}: no row in Commands" for c in commands if f"nerfels {c}" not in listed]
    for mod in modules:
        if mod in packages or mod in own or mod in by_module:
            continue
        parts = mod.split(".")
        holder = next((".".join(parts[:k]) for k in range(len(parts) - 1, 0, -1) if ".".join(parts[:k]) in packages),
                      None)
        if holder is None or parts[-1] not in _components(" | ".join(packages[holder][1:])):
            out.append(f"module {mod}: named in no row (its package's row {holder}, or Modules)")
    # dotted names in the rows: relative to the row's module, else to nerfels or nerfels_viz
    # (not file names, `diagnose.py`, nor entry-point groups, `nerfels.benchmarks`)
    groups = entry_point_groups()
    for name, row in [*packages.items(), *own.items()]:
        bases = [b for b in (name, *PACKAGES) if b in known]
        for span in re.findall(r"`([^`\n]+)`", " | ".join(row[1:])):
            m = re.fullmatch(r"([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)+)(?:\(.*\))?", span.strip())
            if not m or m.group(1) in groups or re.search(r"\.(py|json|npz|npy|pt|rrd|csv|md|png|txt)$", m.group(1)):
                continue
            dotted = m.group(1)
            if dotted.split(".")[0] in PACKAGES:
                dotted, cands = dotted.split(".", 1)[1], [dotted.split(".")[0]]
            else:
                cands = [b for b in bases if f"{b}.{dotted.split('.')[0]}" in known]
            if cands and not any(_resolves(dotted, b) for b in cands):
                out.append(f"row {name}: `{span}` names nothing in {', '.join(cands)}")
    return out


def test_the_page_names_every_module_and_command_and_nothing_else():
    commands = {m.NAME: m.__name__ for m in _command_modules()}
    assert problems(DOC.read_text(encoding="utf-8"), code_modules(), commands) == []


def test_the_checks_see_a_stale_row_a_missing_module_and_a_wrong_name():
    text = DOC.read_text(encoding="utf-8")
    modules = code_modules()
    commands = {m.NAME: m.__name__ for m in _command_modules()}
    stale = text.replace("| `nerfels.eval.metrics` | summary", "| `nerfels.eval.no_such_module` | summary", 1)
    assert problems(stale, modules, commands) == ["row nerfels.eval.no_such_module: no such module",
                                                  "module nerfels.eval.metrics: named in no row (its package's row "
                                                  "nerfels.eval, or Modules)"]
    wrong = text.replace("`solve.lm.student_sigma`", "`solve.lm.student_sigmas`", 1)
    assert wrong != text
    assert problems(wrong, modules, commands) == [
        "row nerfels.solve: `solve.lm.student_sigmas` names nothing in nerfels"]
    assert problems(text, [*modules, "nerfels.eval.new_module"], {**commands, "newcmd": "nerfels.cli.newcmd"}) == [
        "command newcmd: no row in Commands",
        "module nerfels.eval.new_module: named in no row (its package's row nerfels.eval, or Modules)"]
