"""Reports of evaluation runs: results files, Markdown tables, cumulative error curves.

A run is the dict ``run_evaluation`` writes to ``DIR/results.json``; everything here
reads only its ``method``, ``features``, ``config``, ``pairs`` and ``summary`` keys, so
runs of any method compare side by side.  Plotting uses matplotlib's Agg canvas on a
private ``Figure`` (never pyplot), so it touches no global backend state.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from nerfels.atomic import atomic_write
from nerfels.errors import DatasetError
from nerfels.eval.metrics import AUC_THRESHOLDS_DEG, CUTOFFS_M, as_errors, cumulative_curve, summarize
from nerfels.jsonio import write_json

RESULTS_NAME = "results.json"


def write_json_atomic(path: str | Path, obj: Any) -> None:
    """Write ``obj``, already plain strict JSON data, so that ``path`` is always old or
    new, never torn; ValueError (NaN/Infinity) or TypeError (not JSON data) before
    anything is written.  For values that still need converting (numpy, non-finite
    floats as null) use ``nerfels.jsonio.write_json``."""
    write_json(path, obj, convert=False)


def load_results(path: str | Path) -> dict:
    """Read a run's ``results.json`` (``path`` is the file or its directory).

    DatasetError naming the file when it is missing, not JSON, or lacks the keys a
    report needs.
    """
    path = Path(path)
    if path.is_dir():
        path = path / RESULTS_NAME
    if not path.is_file():
        raise DatasetError(path, "no results file here; run `nerfels eval ... --out DIR` first")
    try:
        results = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise DatasetError(path, f"not valid JSON ({exc})") from None
    if not isinstance(results, dict):
        raise DatasetError(path, f"expected a JSON object, found {type(results).__name__}")
    missing = [k for k in ("method", "features", "config", "pairs") if k not in results]
    if missing:
        raise DatasetError(path, f"not a nerfels results file: missing keys {missing}")
    if not isinstance(results["pairs"], list):
        raise DatasetError(path, "'pairs' must be a list")
    for i, rec in enumerate(results["pairs"]):
        if not isinstance(rec, dict) or not {"ref", "query", "status", "t_err_m", "r_err_deg"} <= set(rec):
            raise DatasetError(path, f"pairs[{i}] lacks ref/query/status/t_err_m/r_err_deg")
        for key in ("t_err_m", "r_err_deg"):
            value = rec[key]  # null (a failed pair, or no ground truth) or an error: a finite number >= 0
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))
                                      or not math.isfinite(value) or value < 0):
                raise DatasetError(path, f"pairs[{i}] ({rec['ref']} -> {rec['query']}): {key} must be null or a "
                                         f"finite number >= 0, found {value!r} (edited by hand, or not written by "
                                         f"`nerfels eval`, which writes strict JSON)")
    return results


def pair_key(rec: dict) -> tuple[str, str] | tuple[str, str, str]:
    """A record's identity: ``(ref, query)``, or ``(scene, ref, query)`` for a pair of a
    collection (the same frame names recur across scenes)."""
    return (rec["ref"], rec["query"]) if rec.get("scene") is None else (rec["scene"], rec["ref"], rec["query"])


def errors_of(results: dict, keys: set[tuple] | None = None,
              scene: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Translation ``[N]`` (m) and rotation ``[N]`` (deg) errors of a run's pairs, failures
    as ``inf``; only the pairs whose :func:`pair_key` is in ``keys`` when given, and only
    those of ``scene`` when given."""
    recs = [p for p in results["pairs"] if (keys is None or pair_key(p) in keys)
            and (scene is None or p.get("scene") == scene)]
    ok = [p["status"] == "ok" for p in recs]
    t = as_errors([p["t_err_m"] if good else None for p, good in zip(recs, ok)], "t_err_m")
    r = as_errors([p["r_err_deg"] if good else None for p, good in zip(recs, ok)], "r_err_deg")
    return t, r


def run_label(results: dict) -> str:
    """A short name for a run: ``method / features``, plus keypoint noise when non-zero."""
    label = f"{results['method']} / {results['features']}"
    noise = (results.get("config") or {}).get("keypoint_noise_px") or 0.0
    if noise:
        label += f" (noise {noise:g} px)"
    return label


def _fmt(x: float | None, digits: int) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100.0 * x:.1f}"


def format_table(runs: Sequence[tuple[str, dict]]) -> str:
    """Markdown: the paper's Table 1 numbers, then the standard metrics, one row per run.

    Args:
        runs: ``(label, results)`` pairs, ``results`` holding ``method``, ``features``
            and ``summary`` (as ``summarize`` returns it).
    """
    cut_head = " | ".join(f"t @{c:g} m | R @{c:g} m | n @{c:g} m" for c in CUTOFFS_M)
    lines = [
        "Mean translation error (m) and rotation error (deg) over the pairs whose translation",
        "error is under each cut-off, and how many pairs that is (the paper's Table 1).",
        "",
        f"| run | method | features | pairs | failed | {cut_head} |",
        "|" + "---|" * (5 + 3 * len(CUTOFFS_M)),
    ]
    for label, res in runs:
        s = res["summary"]
        cells = []
        for c in CUTOFFS_M:
            cut = s["cutoffs"][str(c)]
            cells += [_fmt(cut["mean_t_err_m"], 4), _fmt(cut["mean_r_err_deg"], 4), str(cut["n"])]
        lines.append(
            f"| {label} | {res['method']} | {res['features']} | {s['n_pairs']} | {s['n_failed']} | "
            + " | ".join(cells)
            + " |"
        )
    auc_head = " | ".join(f"AUC @{a:g}° (%)" for a in AUC_THRESHOLDS_DEG)
    lines += [
        "",
        "Medians count failed pairs as infinite error; recalls and AUCs (of the rotation",
        "error) are over all pairs, failures included.",
        "",
        f"| run | median t (m) | median R (deg) | recall 5 cm 5° (%) | recall 10 cm 10° (%) | {auc_head} |",
        "|" + "---|" * (5 + len(AUC_THRESHOLDS_DEG)),
    ]
    for label, res in runs:
        s = res["summary"]
        aucs = " | ".join(_pct(s["auc_r_deg"][f"{a:g}"]) for a in AUC_THRESHOLDS_DEG)
        lines.append(
            f"| {label} | {_fmt(s['median_t_err_m'], 4)} | {_fmt(s['median_r_err_deg'], 3)} | "
            f"{_pct(s['recall']['5cm_5deg'])} | {_pct(s['recall']['10cm_10deg'])} | {aucs} |"
        )
    return "\n".join(lines) + "\n"


def write_table(runs: Sequence[tuple[str, dict]], path: str | Path, title: str | None = None) -> None:
    """Write ``format_table(runs)`` to ``path`` (Markdown), under ``# title`` when given,
    atomically (``nerfels.atomic``: a failed write leaves an earlier file as it was)."""
    text = format_table(runs)
    if title:
        text = f"# {title}\n\n{text}"
    with atomic_write(path) as f:
        f.write(text)


def plot_curves(
    runs: Sequence[tuple[str, Sequence[float | None], Sequence[float | None]]],
    path: str | Path,
    t_max_m: float = 1.0,
    r_max_deg: float = 20.0,
    size_px: tuple[int, int] = (1200, 480),
    dpi: int = 100,
) -> None:
    """Cumulative error curves of several runs overlaid, translation left, rotation right.

    Args:
        runs: ``(label, t_errs [N] metres, r_errs [N] degrees)`` per run; failed pairs
            as ``inf`` or None (they keep the curve below 1: the y axis is the fraction
            of all the run's pairs with error at most x).
        path: the PNG to write, ``size_px`` (width, height) pixels.
        t_max_m, r_max_deg: x-axis ranges.
    """
    # Agg canvas on a private Figure: no pyplot, no global backend switch, no GUI.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    ax_t, ax_r = fig.subplots(1, 2)
    for label, t_errs, r_errs in runs:
        t, r = as_errors(t_errs, "t_errs"), as_errors(r_errs, "r_errs")
        n_failed = int((~np.isfinite(t) | ~np.isfinite(r)).sum())
        name = f"{label} ({t.size} pairs, {n_failed} failed)"
        line = None
        for ax, errs, x_max in ((ax_t, t, t_max_m), (ax_r, r, r_max_deg)):
            x, y = cumulative_curve(errs)
            # A step curve from (0, 0), held at its last value to the axis end.
            xs = np.concatenate([[0.0], x, [max(x_max, x[-1] if x.size else 0.0)]])
            ys = np.concatenate([[0.0], y, [y[-1] if y.size else 0.0]])
            kw = {"color": line.get_color()} if line is not None else {}
            (line,) = ax.step(xs, ys, where="post", label=name, **kw)
    for c in CUTOFFS_M:
        if c <= t_max_m:
            ax_t.axvline(c, color="0.7", lw=0.8, ls="--", zorder=0)
    # Small margins, so that curves of exact runs (x = 0) and at 100% stay visible.
    ax_t.set(xlim=(-0.01 * t_max_m, t_max_m), ylim=(0, 1.02), xlabel="translation error (m)", ylabel="fraction of pairs")
    ax_r.set(xlim=(-0.01 * r_max_deg, r_max_deg), ylim=(0, 1.02), xlabel="rotation error (deg)", ylabel="fraction of pairs")
    ax_t.set_title("Cumulative translation error")
    ax_r.set_title("Cumulative rotation error")
    for ax in (ax_t, ax_r):
        ax.grid(True, alpha=0.3)
    ax_r.legend(loc="lower right", fontsize="small")
    fig.tight_layout()
    # No bbox_inches="tight": it would change the pixel size the caller asked for.
    with atomic_write(path, "wb") as f:  # a failed write leaves an earlier PNG as it was
        fig.savefig(f, dpi=dpi, format="png")


def zoomed_range(errs: Sequence[np.ndarray], cap: float, floor: float, q: float = 95.0,
                 margin: float = 1.25) -> float:
    """An x-axis end that shows where the errors lie: ``margin`` x the ``q``-th percentile
    of every finite error in ``errs`` (all runs together), within ``[floor, cap]``; ``cap``
    when none is finite."""
    finite = np.concatenate([np.asarray(e, np.float64)[np.isfinite(np.asarray(e, np.float64))] for e in errs]
                            or [np.zeros(0)])
    if finite.size == 0:
        return float(cap)
    return float(min(cap, max(floor, margin * np.percentile(finite, q))))


def pair_deltas(labels: Sequence[str], loaded: Sequence[dict], pnp: int, keys: set | None = None) -> list[dict]:
    """Per pair common to every run (and in ``keys``, ``pair_key``s, when given: the
    caller's pairs of one dataset), each run's errors and its change against run ``pnp``
    (``t`` in metres, ``r`` in degrees; None where a run failed the pair), in the pnp
    run's pair order."""
    by_key = [{pair_key(p): p for p in res["pairs"]} for res in loaded]
    common = set.intersection(*(set(b) for b in by_key))
    if keys is not None:
        common &= set(keys)

    def err(rec):
        if rec["status"] != "ok" or rec.get("t_err_m") is None or rec.get("r_err_deg") is None:
            return None
        return float(rec["t_err_m"]), float(rec["r_err_deg"])

    rows = []
    for p in loaded[pnp]["pairs"]:
        key = pair_key(p)
        if key not in common:
            continue
        base = err(p)
        row = {"pair": " -> ".join(key[-2:]) if len(key) == 2 else f"{key[0]}: {key[1]} -> {key[2]}", "runs": {}}
        for lab, b in zip(labels, by_key):
            e = err(b[key])
            d = None if e is None or base is None else (e[0] - base[0], e[1] - base[1])
            row["runs"][lab] = {"t_err_m": None if e is None else e[0], "r_err_deg": None if e is None else e[1],
                                "dt_m": None if d is None else d[0], "dr_deg": None if d is None else d[1]}
        rows.append(row)
    return rows


def format_pair_deltas(rows: list[dict], pnp_label: str) -> str:
    """Markdown: one row per pair, PnP's errors (cm, deg) then each other run's change
    against them (negative: nearer the ground truth; "failed" where a run failed)."""
    if not rows:
        return ""
    others = [lab for lab in rows[0]["runs"] if lab != pnp_label]
    head = ["pair", f"{pnp_label} (cm, deg)"] + [f"{lab}: change (cm, deg)" for lab in others]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        b = row["runs"][pnp_label]
        cells = [row["pair"], "failed" if b["t_err_m"] is None else f"{100 * b['t_err_m']:.2f}, {b['r_err_deg']:.3f}"]
        for lab in others:
            r = row["runs"][lab]
            if r["t_err_m"] is None:
                cells.append("failed")
            elif r["dt_m"] is None:
                cells.append(f"{100 * r['t_err_m']:.2f}, {r['r_err_deg']:.3f} (PnP failed)")
            else:
                cells.append(f"{100 * r['dt_m']:+.2f}, {r['dr_deg']:+.3f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def scene_rows(results: dict) -> list[tuple[str, dict]]:
    """``(label, results)`` rows for :func:`format_table`: the run over all its pairs, and
    for a collection's run one row per scene (in pairs-file order) over that scene's."""
    label = run_label(results)
    scenes = list(dict.fromkeys(p["scene"] for p in results["pairs"] if p.get("scene") is not None))
    if not scenes:
        return [(label, results)]
    rows = [(f"{label}: all {len(scenes)} scenes", results)]
    rows += [(scene, {**results, "summary": summarize(*errors_of(results, scene=scene))}) for scene in scenes]
    return rows


def write_run_report(results: dict, out_dir: str | Path) -> None:
    """``table.md`` (one row per scene after the total, for a collection) and
    ``curves.png`` of one run in ``out_dir``."""
    out_dir = Path(out_dir)
    label = run_label(results)
    write_table(scene_rows(results), out_dir / "table.md", title=f"{label} on {results.get('dataset', '?')}")
    t, r = errors_of(results)
    plot_curves([(label, t, r)], out_dir / "curves.png")


def _unique_labels(results: Sequence[dict], dirs: Sequence[Path]) -> list[str]:
    base = [run_label(r) for r in results]
    labels = [f"{lab} [{d.name}]" if base.count(lab) > 1 else lab for lab, d in zip(base, dirs)]
    # Still clashing (same directory name twice): fall back to the position.
    return [f"{lab} #{i + 1}" if labels.count(lab) > 1 else lab for i, lab in enumerate(labels)]


def _dataset_id(results: dict) -> str:
    """A run's dataset as one comparable string: the absolute, normalised path where it
    exists here, else the path as the run stored it."""
    import os

    d = str(results.get("dataset"))
    return os.path.normpath(os.path.abspath(d)) if Path(d).exists() else os.path.normpath(d)


COMPARE_FILES = ("table.md", "curves.png", "compare.json", "paired.png")
"""What :func:`compare_runs` writes into its folder (``paired.png`` with a baseline only)."""


def compare_runs(run_dirs: Sequence[str | Path], out_dir: str | Path, *, baseline: str | Path | None = None,
                 reference: str | Path | None = None, draws: int = 2000, seed: int = 0, confidence: float = 0.9,
                 line: float | None = None, overwrite: bool = False) -> dict:
    """Overlay several runs: ``table.md``, ``curves.png`` and ``compare.json`` in ``out_dir``.

    An ``out_dir`` that already holds one of ``COMPARE_FILES`` is kept
    (``nerfels.errors.OutputExistsError``, before any run is read) unless ``overwrite``, as
    ``nerfels compare`` keeps them without ``--overwrite``; the folder's other files never count.

    Each run's numbers are over its own pairs.  When the runs did not evaluate the same
    pairs, the table adds a second section over the pairs common to all of them (and
    ``compare.json`` a ``summary_common`` per run), since numbers over different pairs
    do not compare.

    With ``baseline`` (a run folder, added first when it is not among ``run_dirs``) every
    other run is judged against it pair by pair (``nerfels.eval.paired``: sign test,
    Wilcoxon, seeded bootstrap of the ratio and change of the medians, ``draws`` /
    ``seed`` / ``confidence``; ``line``: where e.g. 0.75 lies against each ratio's
    interval), on the pairs both hold, the baseline's failures left out and counted: a
    section of table.md, ``compare.json["paired"]`` and ``paired.png``.  With
    ``reference`` (a JSON of a pose per pair, ``paired.read_reference``) every error,
    in every table and curve, is the pose's distance from that reference instead of the
    dataset's truth (``compare.json["reference"]``).

    Returns the ``compare.json`` dict.
    """
    from nerfels.errors import keep_existing

    keep_existing("out_dir", out_dir, overwrite=overwrite, inside=COMPARE_FILES,
                  how="pass overwrite=True to replace it")
    dirs = [Path(d) for d in run_dirs]
    if not dirs:
        raise DatasetError(Path(out_dir), "compare needs at least one run directory")
    base_index = None
    if baseline is not None:
        import os

        def folder(p: Path) -> Path:  # a run given as its results.json: its folder
            return p.parent if p.name == RESULTS_NAME and p.is_file() else p

        bdir = folder(Path(baseline))
        same = [i for i, d in enumerate(dirs)
                if bdir.is_dir() and folder(d).is_dir() and os.path.samefile(folder(d), bdir)]
        if not same:
            load_results(bdir)  # a bad baseline is one line naming it, before anything else
            dirs = [bdir] + dirs
        base_index = same[0] if same else 0
    ref = None
    if reference is not None:
        from nerfels.eval.paired import read_reference

        ref = read_reference(reference)
    loaded = [load_results(d) for d in dirs]
    n_ref_failed = 0
    if ref is not None:
        from nerfels.eval.paired import rescore

        for i, d in enumerate(dirs):
            loaded[i], left = rescore(loaded[i], ref, str(d))
            n_ref_failed = max(n_ref_failed, left)
    for res in loaded:
        # Summaries are recomputed from the pairs: older or partial files compare too.
        res["summary"] = summarize(*errors_of(res))
    labels = _unique_labels(loaded, dirs)
    # A pair is its frames *in its dataset*: runs of two sequences whose frame names match
    # share no pair.
    datasets = [_dataset_id(res) for res in loaded]
    if base_index is not None:
        for i, ds in enumerate(datasets):
            if ds != datasets[base_index]:
                raise DatasetError(dirs[i], f"evaluated {ds}, the baseline ({dirs[base_index]}) {datasets[base_index]}: "
                                   "no pair to judge against it")
    key_sets = [{(ds, *pair_key(p)) for p in res["pairs"]} for ds, res in zip(datasets, loaded)]
    common_ds = set.intersection(*key_sets)
    common = {k[1:] for k in common_ds}
    same_pairs = all(k == key_sets[0] for k in key_sets)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    text = "# Comparison\n\n" + format_table(list(zip(labels, loaded)))
    runs_json = []
    for d, label, res in zip(dirs, labels, loaded):
        entry = {
            "dir": str(d),
            "label": label,
            "dataset": res.get("dataset"),
            "method": res["method"],
            "features": res["features"],
            "config": res["config"],
            "summary": res["summary"],
        }
        if not same_pairs:
            entry["summary_common"] = summarize(*errors_of(res, common))
        runs_json.append(entry)
    if not same_pairs:
        common_runs = [(lab, {**res, "summary": e["summary_common"]}) for lab, res, e in zip(labels, loaded, runs_json)]
        differ = (f" on {len(set(datasets))} different datasets ({', '.join(sorted(set(datasets)))})"
                  if len(set(datasets)) > 1 else "")
        counts = ", ".join(str(len(k)) for k in key_sets)
        if common_ds:
            text += (
                f"\n## Over the {len(common_ds)} pairs common to all runs\n\n"
                f"The runs evaluated different pairs{differ} ({counts}); "
                "only these numbers compare like with like.\n\n" + format_table(common_runs)
            )
        else:  # tables of nothing, all dashes, read as if the runs had been compared (session 15's probe)
            text += (f"\n## No pair common to all runs\n\nThe runs evaluated different pairs{differ} ({counts}) "
                     "and share none: each table above is over its run's own pairs, and nothing here compares "
                     "like with like.\n")
    pnp = next((i for i, res in enumerate(loaded) if res["method"] == "pnp"), None)
    deltas = None
    if pnp is not None and len(loaded) > 1 and not common_ds:
        deltas = []  # no pair to put side by side: said once above, no empty per-pair table
    elif pnp is not None and len(loaded) > 1:
        deltas = pair_deltas(labels, loaded, pnp, keys=common if len(common_ds) else set())
        text += (f"\n## Per pair against {labels[pnp]}\n\n{len(deltas)} pairs that every run solved or failed; each run's change "
                 "of the translation (cm) and rotation (deg) error against PnP's (negative: nearer the ground "
                 "truth).\n\n" + format_pair_deltas(deltas, labels[pnp]))
    paired_doc = None
    if base_index is not None and len(loaded) > 1:
        from nerfels.eval.paired import compare_paired, format_paired, plot_paired

        others = [(lab, res) for i, (lab, res) in enumerate(zip(labels, loaded)) if i != base_index]
        paired_doc = compare_paired(loaded[base_index], others, baseline_label=labels[base_index], common=True,
                                    draws=draws, seed=seed, confidence=confidence)
        paired_doc["reference"] = None if ref is None else ref.path
        paired_doc["n_reference_failed"] = n_ref_failed
        text += (f"\n## Paired against {labels[base_index]}\n\n"
                 "Each run against the baseline on the pairs both hold that the baseline solved (a failure of the run "
                 "counted as an infinite error).  Ratio: the run's median over the baseline's; change of the median: "
                 "the run's median minus the baseline's; both with percentile intervals of a seeded paired bootstrap "
                 f"({draws} draws, seed {seed}).  Nearer: pairs where the run's error is below the baseline's, with the "
                 "exact two-sided sign test's p; Wilcoxon: the signed-rank test's two-sided p.\n\n"
                 + format_paired(paired_doc, line=line))
        plot_paired(paired_doc, out_dir / "paired.png")
    if ref is not None:
        note = (f"Errors against the reference poses of {ref.path}, not the dataset's truth"
                + (f" ({n_ref_failed} pairs it failed left out)" if n_ref_failed else "") + ".\n\n")
        text = text.replace("# Comparison\n\n", "# Comparison\n\n" + note, 1)
    with atomic_write(out_dir / "table.md") as f:  # every output atomic: a failure leaves the old one
        f.write(text)
    curves = [(lab, *errors_of(res)) for lab, res in zip(labels, loaded)]
    # zoomed to the data: the axes end a little past where 95% of every run's finite errors lie
    plot_curves(curves, out_dir / "curves.png", t_max_m=zoomed_range([c[1] for c in curves], 1.0, 1e-3),
                r_max_deg=zoomed_range([c[2] for c in curves], 20.0, 1e-2))
    compare = {"runs": runs_json, "same_pairs": same_pairs, "n_common_pairs": len(common_ds)}
    if deltas is not None:
        compare["pairs_against_pnp"] = deltas
    if ref is not None:
        compare["reference"] = {"path": ref.path, "n_reference_failed": n_ref_failed}
    if paired_doc is not None:
        compare["paired"] = paired_doc
    write_json(out_dir / "compare.json", compare)
    return compare
