"""Read an evaluation pairs file: one reference/query pair per row of a CSV.

The file has the header ``ref,query,overlap,rot_deg,trans_m``: the two frame names as
the sequence's reader reports them, the pair's symmetric overlap in ``[0, 1]`` and its
ground-truth relative rotation (degrees) and translation (metres).  The last three
columns describe the pair (how it was selected); the harness recomputes the ground
truth from the sequence's poses, so they are informational.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

from nerfels.errors import DatasetError

PAIRS_HEADER = ("ref", "query", "overlap", "rot_deg", "trans_m")


@dataclass(frozen=True)
class Pair:
    """One evaluation pair.

    Attributes:
        ref: reference frame name.
        query: query frame name.
        overlap: symmetric overlap of the two views, in ``[0, 1]``.
        rot_deg: ground-truth relative rotation angle, degrees.
        trans_m: ground-truth relative translation, metres.
        line: 1-based line of the pairs file it came from (0 when built in code),
            so that errors about a pair can point at the file.
    """

    ref: str
    query: str
    overlap: float = math.nan
    rot_deg: float = math.nan
    trans_m: float = math.nan
    line: int = 0

    @property
    def key(self) -> tuple[str, str]:
        """``(ref, query)``: how results are matched to pairs."""
        return (self.ref, self.query)


def read_pairs(path: str | Path) -> list[Pair]:
    """Parse a pairs CSV; DatasetError naming the file and line on anything malformed.

    Checks the header (exactly ``ref,query,overlap,rot_deg,trans_m``), the column count
    of every row, that names are non-empty and distinct within a pair, that the numbers
    are finite with ``overlap`` in ``[0, 1]`` and non-negative motions, and that no pair
    is listed twice (results are keyed by ``(ref, query)``).
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "pairs file not found")
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    # Blank lines (a trailing newline, spacing) carry nothing; keep line numbers honest.
    numbered = [(i + 1, row) for i, row in enumerate(rows) if any(cell.strip() for cell in row)]
    if not numbered:
        raise DatasetError(path, f"empty pairs file; expected the header {','.join(PAIRS_HEADER)}")
    header_line, header = numbered[0]
    header = [h.strip() for h in header]
    if tuple(header) != PAIRS_HEADER:
        raise DatasetError(
            path, f"line {header_line}: expected the header {','.join(PAIRS_HEADER)}, found {','.join(header)}"
        )
    pairs: list[Pair] = []
    seen: dict[tuple[str, str], int] = {}
    for line, row in numbered[1:]:
        if len(row) != len(PAIRS_HEADER):
            raise DatasetError(path, f"line {line}: expected {len(PAIRS_HEADER)} columns, found {len(row)}: {row}")
        ref, query = row[0].strip(), row[1].strip()
        if not ref or not query:
            raise DatasetError(path, f"line {line}: empty frame name in {row}")
        if ref == query:
            raise DatasetError(path, f"line {line}: reference and query are the same frame {ref!r}")
        values = {}
        for col, cell in zip(PAIRS_HEADER[2:], row[2:]):
            try:
                v = float(cell)
            except ValueError:
                raise DatasetError(path, f"line {line}: column {col!r} is not a number: {cell!r}") from None
            if not math.isfinite(v):
                raise DatasetError(path, f"line {line}: column {col!r} must be finite, found {cell!r}")
            values[col] = v
        if not 0.0 <= values["overlap"] <= 1.0:
            raise DatasetError(path, f"line {line}: overlap must be in [0, 1], found {values['overlap']}")
        for col in ("rot_deg", "trans_m"):
            if values[col] < 0.0:
                raise DatasetError(path, f"line {line}: {col} must be >= 0, found {values[col]}")
        if (ref, query) in seen:
            raise DatasetError(path, f"line {line}: pair {ref},{query} already listed on line {seen[(ref, query)]}")
        seen[(ref, query)] = line
        pairs.append(Pair(ref, query, values["overlap"], values["rot_deg"], values["trans_m"], line))
    if not pairs:
        raise DatasetError(path, "no pairs after the header")
    return pairs
