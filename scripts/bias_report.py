"""Tables of docs/results.md §3.16 from the runs of scripts/results_bias.sh.

For each sequence folder under --out (synth, holo24, kitchen, holo4) and each candidate
cause: the drift from the truth before and after the change (medians over the pairs both
runs finished and PnP solved), PnP's own error on those pairs, and how many pairs end
nearer the truth after the change.

    python scripts/bias_report.py --out runs/drift
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

GEOMETRY_DEPTH = ("patch geometry (`planar`): fronto-parallel → per-pixel reference depth", "planar-noise",
                  "planar-depth", "--method planar --option preset=noise --option plane=depth")
GEOMETRY_FIT = ("patch geometry (`planar`): fronto-parallel → plane fitted to the depth", "planar-noise", "planar-fit",
                "--method planar --option preset=noise --option plane=fit")
TAU = ("splat soft z-test (`simulated`): tau 0.02 m → 1 m", "simulated-noise", "sim-tau1",
       "--method simulated --option preset=noise --option tau=1.0")
ROWS = {
    "synth": [GEOMETRY_DEPTH, GEOMETRY_FIT, TAU,
              ("splat footprint (`simulated`): sigma_scale / sigma_min_px 0.5 / 0.5 → 0.3 / 0.3", "simulated-noise",
               "sim-sharp", "--method simulated --option preset=noise --option sigma_scale=0.3 --option sigma_min_px=0.3"),
              ("query blurred to the splat's sharpness (`simulated`): 0 → 0.7 px", "simulated-noise", "sim-qblur07",
               "--method simulated --option preset=noise --option query_blur_px=0.7"),
              ("border mask (`simulated`): mask_alpha 0.5 → 0.9", "simulated-noise", "sim-alpha09",
               "--method simulated --option preset=noise --option mask_alpha=0.9"),
              ("LM stopping (`simulated`): 50 → 200 iterations", "simulated-noise", "sim-iters200",
               "--method simulated --option preset=noise --option iters=200")],
    "holo24": [GEOMETRY_DEPTH, GEOMETRY_FIT,
               ("robust kernel (`planar`, depth geometry): none → Cauchy", "planar-depth", "planar-depth-cauchy",
                "--method planar --option preset=noise --option plane=depth --option robust_photo=cauchy"),
               ("per-patch affine brightness (`planar`, depth geometry): off → on", "planar-depth",
                "planar-depth-affine",
                "--method planar --option preset=noise --option plane=depth --option affine_brightness=true"),
               TAU],
    "kitchen": [GEOMETRY_DEPTH, GEOMETRY_FIT, TAU],
    "holo4": [("query blurred to the Nerfels' sharpness (`nerfels`, shipped model): 0 → 2 px", "../holo24/nerfels-noise",
               "nerfels-qblur2", "--method nerfels --model assets/models/hololens-000/model.pt --option preset=noise "
               "--option query_blur_px=2")],
}


def load(path: Path) -> dict:
    """The ok records of ``path``, and of the runs beside it named ``<run>-<letter>`` (one
    run's pairs split over processes: ``nerfels-qblur2-b``)."""
    out = {}
    for f in [path, *sorted(path.parent.parent.glob(path.parent.name + "-?/" + path.name))]:
        try:
            d = json.loads(f.read_text())
        except FileNotFoundError:
            continue
        out.update({(x["ref"], x["query"]): x for x in d["pairs"] if x["status"] == "ok"})
    return out


def table(folder: Path) -> str:
    pnp = load(folder / "pnp" / "results.json") or load(folder.parent / "holo24" / "pnp" / "results.json")
    lines = [f"{folder.name}", "",
             "| candidate cause (what changed) | pairs | PnP's error R (deg) / t (cm) | drift before | drift after "
             "| pairs nearer the truth after (R / t) | options (with `--start gt --option reprojection=false`) |",
             "|---|---|---|---|---|---|---|"]
    for label, a, b, cmd in ROWS.get(folder.name, []):
        A, B = load(folder / a / "results.json"), load(folder / b / "results.json")
        keys = [k for k in B if k in A and k in pnp]
        if not keys:
            continue

        def med(D, key, s=1.0):
            return float(np.median([D[k][key] * s for k in keys]))

        nr = sum(B[k]["r_err_deg"] < A[k]["r_err_deg"] for k in keys)
        nt = sum(B[k]["t_err_m"] < A[k]["t_err_m"] for k in keys)
        lines.append(f"| {label} | {len(keys)} | {med(pnp, 'r_err_deg'):.3f} / {med(pnp, 't_err_m', 100):.2f} "
                     f"| {med(A, 'r_err_deg'):.3f} / {med(A, 't_err_m', 100):.2f} "
                     f"| {med(B, 'r_err_deg'):.3f} / {med(B, 't_err_m', 100):.2f} | {nr} / {nt} | `{cmd}` |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/drift", type=Path)
    args = ap.parse_args()
    print("\n\n".join(table(args.out / s) for s in ROWS if (args.out / s).is_dir()))


if __name__ == "__main__":
    main()
