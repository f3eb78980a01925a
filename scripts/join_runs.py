"""Join runs of one config on disjoint pairs into one run (docs/results.md §3.76).

A run cut for time (§3.72's `photo_weight=chi2` row on 29 of the 51 weak pairs) is finished by running
the other pairs into a second folder: `nerfels eval` would resume the first folder only from the same
checkout, since a run's config stores the model's resolved path.  This writes OUT/results.json with
every pair of PAIRS, in the pairs file's order, taken from the one part that holds it, so `nerfels
compare` reads the joined run as one.

    python scripts/join_runs.py OUT PART [PART ...] --pairs CSV [--ignore KEY ...]

Refused (exit 1, naming the part and the field): a part that is not complete, parts whose dataset or
config differ in any key but ``nerfels_version`` and the ``--ignore`` ones (say why in the report: e.g.
``model_path`` when the same tracked model file lies in another worktree, for parts written before
session 18: since then a config holds ``model_sha256`` and two parts with the same hash may differ in
``model_path``, as ``nerfels eval`` resumes them), a pair two parts hold, a
pair of PAIRS no part holds, or a pair a part holds that PAIRS lacks.  An existing OUT/results.json is
kept unless ``--overwrite``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path


def _key(p: dict) -> tuple:
    return p.get("scene"), p["ref"], p["query"]


def join(parts: list[dict], names: list[str], pair_keys: list[tuple], ignore: set[str]) -> dict:
    """One results dict from ``parts`` (loaded ``results.json`` dicts, named ``names`` in errors)
    holding the pairs ``pair_keys`` (``(scene, ref, query)``, in order).  ValueError on any mismatch."""
    skip = {"nerfels_version"} | ignore
    first = parts[0]
    for name, part in zip(names, parts):
        if not part.get("complete"):
            raise ValueError(f"{name}: not complete (finish or resume it first)")
        if part.get("dataset") != first.get("dataset"):
            raise ValueError(f"{name}: dataset {part.get('dataset')!r}, the first part's {first.get('dataset')!r}")
        a, b = first.get("config", {}), part.get("config", {})
        same_model = a.get("model_sha256") is not None and a.get("model_sha256") == b.get("model_sha256")
        differ = [k for k in sorted(set(a) | set(b))
                  if k not in skip and a.get(k) != b.get(k) and not (same_model and k == "model_path")]
        if differ:
            raise ValueError(f"{name}: config differs from {names[0]}'s in " +
                             "; ".join(f"{k}: {b.get(k)!r} against {a.get(k)!r}" for k in differ))
    held: dict[tuple, dict] = {}
    for name, part in zip(names, parts):
        for p in part["pairs"]:
            k = _key(p)
            if k in held:
                raise ValueError(f"{name}: pair {k[1]},{k[2]} is held by another part too")
            held[k] = p
    wanted = set(pair_keys)
    extra = [k for k in held if k not in wanted]
    if extra:
        raise ValueError(f"pair {extra[0][1]},{extra[0][2]} (and {len(extra) - 1} more) is not in the pairs file")
    missing = [k for k in pair_keys if k not in held]
    if missing:
        raise ValueError(f"pair {missing[0][1]},{missing[0][2]} (and {len(missing) - 1} more) is in no part")
    out = {k: v for k, v in first.items() if k != "pairs"}
    out["joined_from"] = list(names)
    out["pairs"] = [held[k] for k in pair_keys]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("parts", nargs="+", help="run folders holding results.json")
    ap.add_argument("--pairs", required=True, help="the joined run's pairs file (ref,query,... with a header)")
    ap.add_argument("--ignore", action="append", default=[], help="a config key allowed to differ")
    ap.add_argument("--overwrite", action="store_true")
    a = ap.parse_args(argv)
    target = Path(a.out) / "results.json"
    if target.exists() and not a.overwrite:
        print(f"{target} exists: pass --overwrite to replace it", file=sys.stderr)
        return 1
    with open(a.pairs, newline="") as f:
        keys = [(r.get("scene") or None, r["ref"], r["query"]) for r in csv.DictReader(f)]
    parts = [json.loads((Path(p) / "results.json").read_text()) for p in a.parts]
    try:
        res = join(parts, a.parts, keys, set(a.ignore))
    except ValueError as e:
        print(f"join_runs: {e}", file=sys.stderr)
        return 1
    res["pairs_file"] = str(Path(a.pairs).resolve())
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(json.dumps(res, indent=1))
    print(f"{target}: {len(res['pairs'])} pairs from {len(parts)} parts")
    return 0


if __name__ == "__main__":
    sys.exit(main())
