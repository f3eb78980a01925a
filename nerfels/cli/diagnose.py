"""``nerfels diagnose``: where one pair's pose information is, term by term and patch by patch."""

from __future__ import annotations

import argparse
from pathlib import Path

from nerfels.cli._args import (add_cache_arguments, add_method_arguments, add_overwrite_argument, add_threads_argument,
                               method_spec)

NAME = "diagnose"
HELP = "Each term's and each patch's gradient, Hessian, bias and covariance at the truth, start and final pose."
EPILOG = """\
Solves the pair once with --method (a photometric refining method: colour, planar,
simulated, nerfels, nerfels-known) from --start (pnp or gt), then evaluates that
refinement's objective (its finest level, as the solver weighs it: noise scales,
lambda_photo, kernels) at the ground truth, the start and the final pose
(nerfels.solve.information).  Writes DIR/diagnosis.json:

  at.<gt|start|final>.terms.<reprojection|photometric|joint>: gradient [6], hessian
    [6x6] (Gauss-Newton), shift [6] (-H^+ g: the step that term alone would take; at
    gt its bias), shift_t_m, shift_r_deg (the size of that step as a pose error),
    rank, fisher and covariance [6x6], sigma_t_m [3], sigma_r_deg [3] (the pose
    standard deviations the term implies; null where it does not see an axis),
    centre_cov_m2 [3x3] (query camera centre, reference frame), sigma, cost, n;
  at.<...>.patches: the same per patch, with centre_px and pull_px (the image motion
    of the patch's anchor that its own shift would cause);
  ratio.<gt|start|final>: photometric against reprojection information (traces of
    the rotation and translation blocks of the fisher; sigma ratios per axis);
  slices: axes (rx ry rz tx ty tz), offsets_t_m, offsets_r_deg, centre (gt), marks
    {gt, pnp, start, final} (each pose's twist coordinates about the centre, degrees
    and metres), terms.<reprojection|photometric|total> [6][n]: each term's cost along
    each axis;
  errors {pnp, start, final} against the truth, poses, method, options, config;
  with --fd-step H, at.<...>.secant: {fd_step, terms, patches (with centre_px and
    pull_px), in_cost, sigmas, ratio}: the same figures with every Jacobian a secant
    over +-H (rad / m of the twist: the slope of the residuals over that step, the
    query image sampled at the moved pixels included; for the Nerfels and the splat,
    lm_jacobian=central-differences at lm_fd_step=H; LM's own under
    lm_jacobian=secant), beside the exact ones: a cost
    rough at a scale finer than H has an exact Hessian that counts the roughness as
    information (docs/results.md §3.49); without --fd-step there is no secant key.

and DIR/diagnosis.png: the six cost slices (each term relative to its minimum over the
slice, truth, PnP, start and final marked) and the query image with each patch's pull
at the truth and at the final pose drawn as arrows (scaled up when short; the legend
says by how much); with --fd-step the secant pulls are drawn beside them (dashed) and
each term's sigmas and shift at the truth, exact against secant, written under the
image.  Axes are the left twist's (query camera frame, docs/conventions.md).  An existing
DIR/diagnosis.json or diagnosis.png is kept (exit 1, before the solve) unless --overwrite;
DIR's other files are never touched.

examples:
  nerfels diagnose out/room0 --ref 10 --query 14 --method planar --start gt --out runs/diag
  nerfels diagnose ../shared/data/hololens-000 --ref 0 --query 2 --method simulated --start gt \\
      --option preset=noise --option reprojection=false --out runs/diag-holo
  nerfels diagnose out/room0 --ref 10 --query 14 --method nerfels --model model.pt --out runs/diag-nerfels
  nerfels diagnose out/room0 --ref 10 --query 14 --method nerfels --model model.pt --fd-step 0.001 \\
      --out runs/diag-secant      # beside the exact figures, the secant's over 1 mm / 1 mrad
"""

DIAGNOSIS_JSON, DIAGNOSIS_PNG = "diagnosis.json", "diagnosis.png"
POSES = ("gt", "start", "final")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET", help="sequence folder (with ground-truth poses)")
    parser.add_argument("--ref", required=True, metavar="NAME", help="reference frame name (or index)")
    parser.add_argument("--query", required=True, metavar="NAME", help="query frame name (or index)")
    add_method_arguments(parser)
    parser.add_argument("--slice-t", type=float, default=0.05, metavar="M",
                        help="cost slices reach +-M metres along each translation axis (default 0.05)")
    parser.add_argument("--slice-r", type=float, default=2.0, metavar="DEG",
                        help="cost slices reach +-DEG degrees about each rotation axis (default 2)")
    parser.add_argument("--slice-n", type=int, default=21, metavar="N",
                        help="poses per slice, odd so that 0 is one of them (default 21)")
    parser.add_argument("--fd-step", type=float, default=None, metavar="H",
                        help="also each figure with the Jacobians as secants over +-H (rad and m of the twist, "
                             "(0, 0.1]; e.g. 0.001: 1 mm / 1 mrad), under at.<pose>.secant (default: off)")
    add_cache_arguments(parser)
    parser.add_argument("--format", default=None, metavar="F", help="dataset format (default: detect)")
    add_threads_argument(parser)
    parser.add_argument("--out", required=True, metavar="DIR", help="folder for diagnosis.json and diagnosis.png")
    add_overwrite_argument(parser, "DIR's diagnosis.json and diagnosis.png")


def _check(args: argparse.Namespace) -> None:
    import math

    from nerfels.errors import ConfigError
    from nerfels.solve.joint import valid_fd_step

    if not (math.isfinite(args.slice_t) and args.slice_t > 0):
        raise ConfigError(f"--slice-t must be a finite number > 0 (metres), got {args.slice_t!r}")
    if not (math.isfinite(args.slice_r) and 0 < args.slice_r <= 90):
        raise ConfigError(f"--slice-r must be in (0, 90] degrees, got {args.slice_r!r}")
    if not (3 <= args.slice_n <= 201 and args.slice_n % 2 == 1):
        raise ConfigError(f"--slice-n must be an odd integer in [3, 201], got {args.slice_n}")
    h = getattr(args, "fd_step", None)
    if h is not None and not valid_fd_step(h):
        raise ConfigError(f"--fd-step must be in (0, 0.1] (rad / m of the twist), got {h!r}")


def information_ratio(terms: dict) -> dict:
    """Photometric against reprojection information of ``pose_information``'s terms: the
    ratio of the fisher traces over the rotation and the translation blocks, and of the
    per-axis standard deviations (photometric / reprojection: < 1 where the photometric
    term knows the axis better)."""
    import numpy as np

    if "photometric" not in terms:
        return {}
    p, r = terms["photometric"], terms["reprojection"]

    def ratio(a, b):
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(b > 0, a / np.where(b > 0, b, 1.0), np.inf)

    return {"trace_r": float(ratio(np.trace(p.fisher[:3, :3]), np.trace(r.fisher[:3, :3]))),
            "trace_t": float(ratio(np.trace(p.fisher[3:, 3:]), np.trace(r.fisher[3:, 3:]))),
            "sigma_r": ratio(p.sigma_r_deg, r.sigma_r_deg), "sigma_t": ratio(p.sigma_t_m, r.sigma_t_m)}


def diagnose(args: argparse.Namespace) -> tuple[dict, object]:
    """Solve the pair and measure its objective (EPILOG): ``(diagnosis.json's object, the
    query frame)``."""
    import dataclasses

    import numpy as np

    from nerfels.errors import ConfigError
    from nerfels.geometry.numpy_ops import nearest_rigid
    from nerfels.methods.stages import RefinementCapture
    from nerfels.pipeline import open_pair, prepare_pair
    from nerfels.solve.information import (AXES, cost_slices, patch_anchors, patch_pulls, pose_information,
                                           twist_coordinates)

    pair = open_pair(args.dataset, args.ref, args.query, format=args.format)
    if pair.T_query_ref_gt is None:
        raise ConfigError(f"{args.dataset}: pair {pair.ref.name} -> {pair.query.name} has no ground-truth pose; "
                          f"a diagnosis measures the objective at the truth")
    from nerfels.atomic import check_writable_folder
    from nerfels.eval.inversion_cache import InversionCache
    from nerfels.methods.memo import PnPMemo

    # before the pair is solved, not after
    for folder, check in ((args.out, check_writable_folder), (args.match_cache, PnPMemo.check_root),
                          (getattr(args, "inversion_cache", None), InversionCache.check_root)):
        if folder is not None:
            check(folder)
    spec = method_spec(args)
    capture = RefinementCapture()
    memo = spec.context.pnp_memo
    if args.match_cache is not None:
        from nerfels.methods.memo import PnPMemo

        memo = PnPMemo(root=args.match_cache)
    inv = spec.context.inversion_memo
    if getattr(args, "inversion_cache", None) is not None:
        from nerfels.eval.inversion_cache import InversionCache
        from nerfels.methods.memo import InversionMemo

        inv = InversionMemo(store=InversionCache(args.inversion_cache))
    spec = dataclasses.replace(spec, context=dataclasses.replace(spec.context, refinement_capture=capture,
                                                                 pnp_memo=memo, inversion_memo=inv))
    result = prepare_pair(pair, spec).estimate()
    if result.status != "ok":
        raise ConfigError(f"{args.method} failed on {pair.ref.name} -> {pair.query.name}: {result.reason}")
    if capture.st is None:
        raise ConfigError(f"method {args.method!r} has no photometric refinement to diagnose; use colour, planar, "
                          f"simulated, nerfels or nerfels-known")
    st, query = capture.st, capture.query
    # the finest level's objective (the images as given), its noise scales estimated at the start
    joint = dataclasses.replace(capture.joint, blur_sigmas=())
    problem, camera = capture.problem()
    poses = {"gt": nearest_rigid(pair.T_query_ref_gt), "pnp": np.asarray(st.pnp_pose, np.float64),
             "start": np.asarray(st.pnp.T_query_ref, np.float64), "final": np.asarray(result.T_query_ref, np.float64)}
    anchors = None if capture.patch_model is None else patch_anchors(capture.patch_model)
    at, ratio = {}, {}
    fd_step = getattr(args, "fd_step", None)

    def measured(T, h=None):
        info = pose_information(problem, T, fd_step=h)
        doc = info.to_dict()
        if anchors is not None and info.patches:
            uv, pull = patch_pulls(anchors, camera, T, np.stack([p.shift for p in info.patches]))
            for p, c, d in zip(doc["patches"], uv, pull):
                p.update(centre_px=c, pull_px=d)
        return info, doc

    for name in POSES:
        info, doc = measured(poses[name])
        if fd_step is not None:
            sec, doc["secant"] = measured(poses[name], fd_step)
            doc["secant"]["ratio"] = information_ratio(sec.terms)
        at[name] = doc
        ratio[name] = information_ratio(info.terms)
    n = args.slice_n
    offsets_t, offsets_r = np.linspace(-args.slice_t, args.slice_t, n), np.linspace(-args.slice_r, args.slice_r, n)
    slices = cost_slices(problem, poses["gt"], offsets_t, offsets_r)
    marks = {k: twist_coordinates(T, poses["gt"]) for k, T in poses.items()}
    errors = {k: dict(zip(("t_err_m", "r_err_deg"), pair.errors(poses[k]))) for k in ("pnp", "start", "final")}
    doc = {
        "ref": pair.ref.name, "query": pair.query.name, "method": args.method, "features": args.features,
        "start": args.start, "options": dict(spec.context.options), "config": joint.to_dict(),
        "status": result.status, "errors": errors, "T_query_ref": poses, "at": at, "ratio": ratio,
        "slices": {"axes": list(AXES), "offsets_t_m": offsets_t, "offsets_r_deg": offsets_r, "centre": "gt",
                   "marks": marks, "terms": slices},
    }
    return doc, query


def diagnosis_figure(doc: dict, rgb, dpi: int = 100):
    """The slices and the pulls (EPILOG) as a matplotlib ``Figure`` on an Agg canvas."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(15, 8.5), dpi=dpi)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, 6, height_ratios=[1, 1.6])
    sl = doc["slices"]
    colours = {"reprojection": "tab:blue", "photometric": "tab:orange", "total": "k"}
    marks = {"gt": ("g", "-"), "pnp": ("tab:red", "--"), "start": ("tab:purple", ":"), "final": ("tab:blue", "-.")}
    for j, axis in enumerate(sl["axes"]):
        ax = fig.add_subplot(grid[0, j])
        x = np.asarray(sl["offsets_r_deg"] if j < 3 else sl["offsets_t_m"], float)
        for term, values in sl["terms"].items():
            y = np.asarray(values[j], float)
            lo, hi = np.nanmin(y), np.nanmax(y)
            ax.plot(x, (y - lo) / (hi - lo if hi > lo else 1.0), color=colours.get(term, "grey"),
                    lw=1.2, ls="--" if term == "total" else "-", label=term, zorder=3 if term == "total" else 2)
        for k, (c, ls) in marks.items():
            ax.axvline(float(sl["marks"][k][j]), color=c, ls=ls, lw=1, label=k)
        ax.set_xlim(x[0], x[-1])
        ax.set_title(f"{axis} ({'deg' if j < 3 else 'm'})", fontsize=9)
        ax.tick_params(labelsize=7)
        if j == 0:
            ax.set_ylabel("cost - min, / range", fontsize=8)
            ax.legend(fontsize=6, loc="upper center")
    ax = fig.add_subplot(grid[1, 1:5])
    ax.imshow(rgb)
    ax.set_axis_off()
    lengths = [np.hypot(*p["pull_px"]) for k in ("gt", "final") for p in doc["at"][k]["patches"] if "pull_px" in p]
    longest = max([v for v in lengths if np.isfinite(v)], default=0.0)
    scale = 1.0 if longest >= 10 or longest == 0 else 10.0 / longest
    secant = "secant" in doc["at"]["gt"]
    sets = [(doc["at"][k]["patches"], c, "-") for k, c in (("gt", "lime"), ("final", "cyan"))]
    if secant:  # the secant pulls beside the exact ones (same scale), dashed
        sets += [(doc["at"][k]["secant"]["patches"], c, "--") for k, c in (("gt", "magenta"), ("final", "orange"))]
    for n, (patches, c, ls) in enumerate(sets):
        for i, p in enumerate(patches):
            if "pull_px" not in p:
                continue
            (u, v), (du, dv) = p["centre_px"], np.nan_to_num(np.asarray(p["pull_px"], float))
            ax.annotate("", xy=(u + scale * du, v + scale * dv), xytext=(u, v),
                        arrowprops=dict(arrowstyle="->", color=c, lw=1.8, ls=ls))
            if n == 0:
                ax.text(u, v, str(i), color="w", fontsize=8, ha="right", va="bottom")
    e = doc["errors"]
    ax.set_title(f"{doc['method']} {doc['ref']} -> {doc['query']} (start {doc['start']}): each patch's pull, at the "
                 f"truth (green) and the final pose (cyan), x{scale:.3g}\nfinal error {100 * e['final']['t_err_m']:.2f}"
                 f" cm / {e['final']['r_err_deg']:.3f} deg; PnP {100 * e['pnp']['t_err_m']:.2f} cm / "
                 f"{e['pnp']['r_err_deg']:.3f} deg", fontsize=9)
    if secant:  # the words under the image, in a strip kept free of the axes
        fig.tight_layout(rect=(0, 0.08, 1, 1))
        fig.text(0.2, 0.07, secant_caption(doc), fontsize=8, va="top", ha="left", family="monospace")
    else:
        fig.tight_layout()
    return fig


def secant_caption(doc: dict) -> str:
    """Each term's sigmas (root sum over the axes) and shift at the truth, exact against
    the secant over ``fd_step`` (``diagnosis.png``'s words under the image)."""
    import math

    import numpy as np

    def rss(v):
        a = np.asarray([math.inf if x is None else x for x in v], float)
        return float(np.sqrt((a ** 2).sum()))

    at = doc["at"]["gt"]
    h = at["secant"]["fd_step"]
    lines = [f"at the truth, exact derivative -> secant over {1000 * h:.3g} mm / mrad (dashed arrows: "
             f"magenta at the truth, orange at the final pose):"]
    for t in ("reprojection", "photometric"):
        if t not in at["terms"]:
            continue
        a, b = at["terms"][t], at["secant"]["terms"][t]
        lines.append(f"  {t:<12} sigma {rss(a['sigma_r_deg']):.3g} -> {rss(b['sigma_r_deg']):.3g} deg, "
                     f"{100 * rss(a['sigma_t_m']):.3g} -> {100 * rss(b['sigma_t_m']):.3g} cm; shift "
                     f"{a['shift_r_deg']:.3g} -> {b['shift_r_deg']:.3g} deg, {100 * a['shift_t_m']:.3g} -> "
                     f"{100 * b['shift_t_m']:.3g} cm")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from nerfels.atomic import atomic_write
    from nerfels.errors import ConfigError, keep_existing
    from nerfels.jsonio import jsonable, write_json
    from nerfels.numerics import set_threads

    _check(args)
    set_threads(args.threads, "--threads")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {args.out}: not a folder")
    keep_existing("--out", args.out, overwrite=args.overwrite, inside=(DIAGNOSIS_JSON, DIAGNOSIS_PNG))
    doc, query = diagnose(args)
    doc = jsonable(doc)
    fig = diagnosis_figure(doc, query.rgb)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / DIAGNOSIS_JSON, doc)
    from nerfels.cli._signals import note_written

    note_written(args, out / DIAGNOSIS_JSON)  # (an interrupt now keeps it, and the PNG is not written)
    with atomic_write(out / DIAGNOSIS_PNG, "wb") as f:
        fig.savefig(f, format="png")
    lines = [f"{args.method} on {doc['ref']} -> {doc['query']} (start {args.start}):"]
    for k in POSES:
        terms = doc["at"][k]["terms"]
        parts = [f"{t} shift {100 * terms[t]['shift_t_m']:.2f} cm / {terms[t]['shift_r_deg']:.3f} deg"
                 for t in ("reprojection", "photometric") if t in terms]
        lines.append(f"  at {k:<5}: " + "; ".join(parts))
        sec = doc["at"][k].get("secant")
        if sec is not None:
            parts = [f"{t} shift {100 * sec['terms'][t]['shift_t_m']:.2f} cm / {sec['terms'][t]['shift_r_deg']:.3f} deg"
                     for t in ("reprojection", "photometric") if t in sec["terms"]]
            lines.append(f"    secant over {sec['fd_step']:g}: " + "; ".join(parts))
    r = doc["ratio"].get("gt") or {}
    if r:
        lines.append(f"  information at the truth, photometric / reprojection: trace R {r['trace_r']:.3g}, "
                     f"trace t {r['trace_t']:.3g}")
    lines.append(f"  wrote {out / DIAGNOSIS_JSON}, {out / DIAGNOSIS_PNG}")
    print("\n".join(lines))
    return 0
