"""Benchmarks: speed targets measured on the machine at hand, as JSON-ready dicts.

Timed tests are flaky on shared CI machines, so speed targets live here instead of
in the test suite.  Each benchmark is a function ``bench_<name>(ctx) -> dict`` that
returns its measurements (seconds, rates) and the target it is compared against,
run by ``nerfels bench`` (``nerfels bench --list`` shows them).  Every benchmark
warms up once and reports the best of ``repeats`` runs, since the slowest runs on a
shared machine measure the other jobs, not the code.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class BenchContext:
    """Inputs every benchmark may use.

    Attributes:
        dataset: an RGB-D sequence to measure on where a benchmark uses real frames
            (None: benchmarks render a small synthetic scene of their own).
        repeats: timed runs per measurement (the best is reported).
        workdir: scratch folder for files a benchmark writes.
        tiny: the smallest configuration each benchmark supports (tests of the JSON's
            keys, not measurements).
        model: a trained ``model.pt`` for the benchmarks that solve with Nerfels on
            ``dataset`` (``pair``); None: the demo's.
        pairs: pairs of the sequence a per-pair benchmark solves (``pair``).
        pair: ``(ref, query)`` frame names of the one pair a benchmark solves
            (``view``'s Run), or None for its default.
        options: ``nerfels`` method options of the configuration ``pair`` measures in
            place of the defaults (a candidate for new defaults, beside the ``paper``
            preset; ``{}``: the defaults).
    """

    dataset: Path | None
    repeats: int
    workdir: Path
    tiny: bool = False
    model: Path | None = None
    pairs: int = 5
    pair: tuple[str, str] | None = None
    options: dict = dataclasses.field(default_factory=dict)


def _best_of(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up: imports, allocations, lazy model loading
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def _synthetic_sequence(ctx: BenchContext, frames: int = 12, width: int = 640, height: int = 480):
    """A cached synthetic sequence under the workdir (rendered once per bench run)."""
    from nerfels.data import open_sequence
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    out = ctx.workdir / f"synth-{frames}-{width}x{height}"
    if not (out / "scene.json").exists():
        write_synthetic_sequence(out, SynthConfig(seed=0, frames=frames, width=width, height=height), progress=False)
    return open_sequence(out)


def _sequence(ctx: BenchContext):
    if ctx.dataset is None:
        return _synthetic_sequence(ctx)
    from nerfels.data import open_sequence

    return open_sequence(ctx.dataset)


def bench_se3(ctx: BenchContext) -> dict:
    """SE(3) exp + log on 100k twists (float64)."""
    import torch

    from nerfels.geometry.se3 import se3_exp, se3_log

    xi = torch.randn(100_000, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    s = _best_of(lambda: se3_log(se3_exp(xi)), ctx.repeats)
    return {"twists": 100_000, "seconds": s, "exp_log_per_s": 100_000 / s}


def bench_synth(ctx: BenchContext) -> dict:
    """Rendering one 640x480 frame of the default synthetic room (issue target: >= 2 frames/s)."""
    from nerfels.data.synth import SynthConfig, build_room, render_frame, room_trajectory

    config = SynthConfig(seed=0, frames=12)
    scene = build_room(config)
    poses, _ = room_trajectory(scene, config)
    s = _best_of(lambda: render_frame(scene, config.K, poses[3], config.width, config.height), ctx.repeats)
    return {"resolution": [config.width, config.height], "seconds_per_frame": s, "frames_per_s": 1 / s,
            "target_frames_per_s": 2.0, "meets_target": 1 / s >= 2.0}


def bench_pairs(ctx: BenchContext) -> dict:
    """Overlap of every pair of a sequence's frames, extrapolated to 100 frames (4950 pairs;
    issue target: under 60 s for every 10th frame of a 1000-frame sequence)."""
    from nerfels.data.pairs import search_pairs

    seq = _sequence(ctx)
    stride = max(1, len(seq) // 24)  # about 24 frames: 276 pairs, enough to time
    t0 = time.perf_counter()
    found = search_pairs(seq, stride=stride, progress=False)
    s = time.perf_counter() - t0
    n_frames = len(range(0, len(seq), stride))
    n_pairs = n_frames * (n_frames - 1) // 2
    per_pair = s / max(n_pairs, 1)
    return {"frames": n_frames, "pairs_tested": n_pairs, "seconds": s, "seconds_per_pair": per_pair,
            "pairs_found": len(found.pairs) if hasattr(found, "pairs") else None,
            "extrapolated_seconds_100_frames": per_pair * 4950, "target_seconds_100_frames": 60.0,
            "meets_target": per_pair * 4950 < 60.0}


def bench_features(ctx: BenchContext) -> dict:
    """Seconds per pair (extract both frames + match) for each feature preset."""
    from nerfels.features import get_features

    seq = _sequence(ctx)
    ref, query = seq[0], seq[min(2, len(seq) - 1)]
    out = {"resolution": [ref.width, ref.height], "presets": {}}
    for name in ("sift", "disk", "aliked+lightglue", "gt"):
        pipe = get_features(name)
        rng = np.random.default_rng(0)
        matches = pipe.match_pair(ref, query, rng)
        s = _best_of(lambda: pipe.match_pair(ref, query, np.random.default_rng(0)), ctx.repeats)
        out["presets"][name] = {"seconds_per_pair": s, "matches": len(matches)}
    return out


def bench_pnp(ctx: BenchContext) -> dict:
    """PnP + RANSAC on 1000 sampled matches with 50% outliers and 1 px noise."""
    from nerfels.pose.pnp import PnPConfig, estimate_pnp

    rng = np.random.default_rng(0)
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    X = np.c_[rng.uniform(-2, 2, (1000, 2)), rng.uniform(2, 6, 1000)]
    uv = X[:, :2] / X[:, 2:] * 500 + [319.5, 239.5] + rng.normal(0, 1, (1000, 2))
    uv[:500] = rng.uniform([0, 0], [640, 480], (500, 2))
    out = {}
    for solver in ("poselib", "opencv"):
        config = PnPConfig(solver=solver, seed=0)
        res = estimate_pnp(X, uv, K, 640, 480, config)
        s = _best_of(lambda: estimate_pnp(X, uv, K, 640, 480, config), ctx.repeats)
        out[solver] = {"seconds": s, "status": res.status, "n_inliers": res.n_inliers}
    return out


def bench_render(ctx: BenchContext) -> dict:
    """Nerfel volume rendering: rays/s for 1024 rays through one sphere, per preset."""
    import torch

    from nerfels.render import DecoderConfig, NerfelDecoder, RenderConfig, render_rays

    g = torch.Generator().manual_seed(0)
    R = 1024
    target = torch.nn.functional.normalize(torch.randn(R, 3, generator=g), dim=-1) * 0.2 * torch.rand(R, 1, generator=g)
    o = torch.tensor([0.0, 0.0, -1.0]).expand(R, 3)
    d = torch.nn.functional.normalize(target - o, dim=-1)
    out = {"rays": R, "torch_threads": torch.get_num_threads(), "presets": {}}
    for preset in ("cpu", "paper"):
        dec = NerfelDecoder(DecoderConfig.preset(preset))
        cfg = RenderConfig.preset(preset)
        code = torch.randn(dec.config.code_dim, generator=g) / 8

        def infer():
            with torch.no_grad():
                render_rays(dec, code, o, d, cfg)

        def train():
            res = render_rays(dec, code, o, d, cfg, train=True, generator=torch.Generator().manual_seed(1))
            res.final.rgb.sum().backward()

        reps = ctx.repeats if preset == "cpu" else 1
        out["presets"][preset] = {"no_grad_rays_per_s": R / _best_of(infer, reps),
                                  "train_rays_per_s": R / _best_of(train, reps)}
    return out


def _refine_run(features: str, ctx_options: dict, ref, query) -> dict:
    """One ``planar`` refinement of a pair: seconds of the refine stage, iterations, the
    cost after every step, and the errors against the frames' poses."""
    from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose
    from nerfels.methods import MethodContext, get_method
    from nerfels.solve.events import Recorder

    method = get_method("planar", MethodContext(features=features, options=ctx_options))
    rec = Recorder()
    res = method.estimate(ref, query, observers=[rec])
    if res.status != "ok":
        return {"status": res.status}
    T_gt = relative_pose(ref.T_world_cam, query.T_world_cam)
    t, r = pose_errors_np(res.T_query_ref, T_gt)
    t0, r0 = pose_errors_np(res.T_query_ref_init, T_gt)
    return {"status": "ok", "seconds": res.seconds["refine"], "iterations": res.extras["iterations"],
            "costs": rec.history("refine", "total"), "t_err_m": t, "r_err_deg": r, "t_err_pnp_m": t0,
            "r_err_pnp_deg": r0}


def bench_solver(ctx: BenchContext) -> dict:
    """Adam-200 against Levenberg-Marquardt on the same pairs and the same objective (Eq. 3,
    planar patches): seconds, iterations, final cost, errors; LM's goal is Adam-200's cost
    in <= 15 iterations and >= 5x less time."""
    if ctx.tiny and ctx.dataset is None:
        seq = _synthetic_sequence(ctx, frames=4, width=160, height=120)
    else:
        seq = _sequence(ctx)
    step = 2 if ctx.dataset is None else 4
    n_pairs = 1 if ctx.tiny else 6
    pairs = [(seq[i], seq[i + step]) for i in range(0, min(len(seq) - step, n_pairs * step), step)][:n_pairs]
    # synthetic: exact matches with 2 px noise; real frames: SIFT
    features, base = ("gt", {"features_keypoint_noise_px": 2.0}) if ctx.dataset is None else ("sift", {})
    if ctx.tiny:
        base["iters"] = 20
    runs = {"adam": [], "lm": []}
    # Warm-up outside the timed runs, once per solver (torch.func's first use costs about a
    # second, which would otherwise land on LM's first pair).
    for solver in ("adam", "lm"):
        _refine_run(features, {**base, "solver": solver}, *pairs[0])
    for ref, query in pairs:
        for solver in ("adam", "lm"):
            runs[solver].append(_refine_run(features, {**base, "solver": solver}, ref, query))
    ok = [i for i in range(len(pairs)) if runs["adam"][i]["status"] == "ok" and runs["lm"][i]["status"] == "ok"]
    out: dict = {"pairs": len(pairs), "pairs_ok": len(ok), "patch_model": "planar",
                 "dataset": str(ctx.dataset) if ctx.dataset else "synthetic"}
    if not ok:
        return out
    to_cost = []
    for i in ok:
        target = runs["adam"][i]["costs"][-1]
        hit = np.flatnonzero(runs["lm"][i]["costs"] <= target * (1 + 1e-9))
        to_cost.append(int(hit[0]) if len(hit) else None)
    for solver in ("adam", "lm"):
        rs = [runs[solver][i] for i in ok]
        out[solver] = {
            "seconds": float(np.sum([r["seconds"] for r in rs])),
            "iterations": float(np.median([r["iterations"] for r in rs])),
            "final_cost": float(np.median([r["costs"][-1] for r in rs])),
            "median_r_err_deg": float(np.median([r["r_err_deg"] for r in rs])),
            "median_t_err_m": float(np.median([r["t_err_m"] for r in rs])),
            "per_pair": [{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r.items() if k != "costs"}
                         | {"final_cost": float(r["costs"][-1])} for r in rs],
        }
    reached = [c for c in to_cost if c is not None]
    out["lm"]["iterations_to_adam_cost"] = float(np.median(reached)) if len(reached) == len(to_cost) else None
    out["lm"]["iterations_to_adam_cost_per_pair"] = to_cost
    out["median_r_err_pnp_deg"] = float(np.median([runs["adam"][i]["r_err_pnp_deg"] for i in ok]))
    out["speedup"] = out["adam"]["seconds"] / max(out["lm"]["seconds"], 1e-12)
    out["meets_target"] = bool(out["lm"]["iterations_to_adam_cost"] is not None
                               and out["lm"]["iterations_to_adam_cost"] <= 15 and out["speedup"] >= 5)
    return out


def bench_eval_backends(ctx: BenchContext) -> dict:
    """``eval --workers 2`` against ``eval --ray`` on a 2-CPU local instance, same pairs
    (issue target: Ray within 10% of processes' throughput), and Ray's start-up seconds."""
    from nerfels.data.pairs import PairRecord, read_pairs_csv, write_pairs_csv
    from nerfels.eval.harness import run_evaluation
    from nerfels.eval.ray_backend import RayOptions, ray_session
    from nerfels.methods import MethodContext

    seq = _synthetic_sequence(ctx, frames=12, width=320, height=240)
    names = seq.names
    pairs = ctx.workdir / "eval-backends-pairs.csv"
    write_pairs_csv(pairs, [PairRecord(names[i], names[j], 0.5, 10.0, 0.3) for i in range(len(names))
                            for j in range(i + 1, len(names)) if j - i <= 3])
    n_pairs = len(read_pairs_csv(pairs))
    context = MethodContext(features="sift")  # pnp with SIFT: a real per-pair cost, no model
    small = n_pairs // 3
    runs: dict[str, dict[int, float]] = {"workers_2": {}, "ray_2_cpus": {}}
    poses = {}

    def evaluate(kind: str, n: int, i: int, **kw) -> None:
        t0 = time.perf_counter()
        res = run_evaluation(seq.root, pairs, "pnp", context, ctx.workdir / f"eval-{kind}-{n}-{i}", max_pairs=n,
                             progress=False, **kw)
        runs[kind][n] = min(runs[kind].get(n, float("inf")), time.perf_counter() - t0)
        if n == n_pairs:
            poses[kind] = [p["T_query_ref"] for p in res["pairs"]]

    for i in range(ctx.repeats):
        for n in (small, n_pairs):
            evaluate("workers_2", n, i, workers=2)
    t0 = time.perf_counter()
    with ray_session(RayOptions(local_cpus=2)):
        startup = time.perf_counter() - t0
        for i in range(ctx.repeats):
            for n in (small, n_pairs):
                evaluate("ray_2_cpus", n, i, ray=RayOptions())
    out = {"pairs": n_pairs, "method": "pnp / sift", "resolution": [seq.width, seq.height],
           "ray_startup_seconds": startup, "identical_poses": poses["workers_2"] == poses["ray_2_cpus"]}
    for kind, times in runs.items():
        # Throughput from the difference of a run of all pairs and one of a third of them:
        # the fixed costs (spawning or reusing workers, building the method) cancel.
        rate = (n_pairs - small) / max(times[n_pairs] - times[small], 1e-9)
        out[kind] = {"seconds_all_pairs": times[n_pairs], f"seconds_{small}_pairs": times[small],
                     "pairs_per_s": rate, "fixed_seconds": times[small] - small / rate}
    out["ray_over_workers"] = out["ray_2_cpus"]["pairs_per_s"] / out["workers_2"]["pairs_per_s"]
    out["target_ratio"] = 0.9
    out["meets_target"] = out["ray_over_workers"] >= 0.9
    return out


def _demo_pair(ctx: BenchContext):
    """``(ref, query, demo assets)``: the demo pair (``nerfels.data.demo``: the recipe's
    synthetic room, rendered once under the workdir and checked against its digest, its
    pair and its decoders)."""
    from nerfels.data import open_sequence
    from nerfels.data.demo import ensure_scene, load_assets

    assets = load_assets()
    scene, _ = ensure_scene(assets, ctx.workdir / "demo-scene", progress=False)
    seq = open_sequence(scene)
    return seq[assets.pair.ref], seq[assets.pair.query], assets


def _pair_run(ctx: BenchContext, model: Path, ref, query) -> dict:
    """One whole ``nerfels`` pair with ``model`` and the defaults, timed cold and warm
    (``bench_pair``'s fields)."""
    from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose
    from nerfels.methods import MethodContext, get_method

    # tiny: the same stages with a handful of iterations each (a test of the JSON's keys)
    options = {"iters": 3, "inversion_iters": 2, "inversion_hypotheses": 2} if ctx.tiny else {}
    t0 = time.perf_counter()
    method = get_method("nerfels", MethodContext(features="sift", model_path=model, options=options))
    build = time.perf_counter() - t0
    runs = []
    for _ in range(1 if ctx.tiny else 1 + ctx.repeats):  # the first is the cold call
        t0 = time.perf_counter()
        res = method.estimate(ref, query)
        runs.append((time.perf_counter() - t0, res))
    cold, _ = runs[0]
    seconds, best = min(runs[1:] or runs, key=lambda r: r[0])
    out = {"pair": [ref.name, query.name], "resolution": [query.width, query.height], "features": "sift",
           "model": str(model), "status": best.status, "build_seconds": build, "cold_seconds": cold,
           "seconds": seconds, "stages": {k: float(v) for k, v in best.seconds.items()}}
    if best.status == "ok":
        T_gt = relative_pose(ref.T_world_cam, query.T_world_cam)
        out["n_nerfels"] = int(best.extras["n_selected"])
        out["iterations"] = int(best.extras["iterations"])
        out["t_err_m"], out["r_err_deg"] = (float(e) for e in pose_errors_np(best.T_query_ref, T_gt))
        out["t_err_pnp_m"], out["r_err_pnp_deg"] = (float(e) for e in pose_errors_np(best.T_query_ref_init, T_gt))
    return out


# The `paper` configuration of `nerfels bench pair`: the refinement's paper preset (Adam,
# 200 iterations, the paper's weighting), every table's "adam-paper" run.  Its inversion
# is the one those tables ran: the method's own for an untextured model, and for a
# textured one `depth` (the default until `depth-fast` replaced it, docs/results.md
# §3.21; the paper's 300 steps of 16 hypotheses on every pixel is minutes a Nerfel on a
# CPU, and no table ran it).
PAPER_OPTIONS = {"preset": "paper"}
PAPER_TEXTURED_INVERSION = {"inversion_preset": "depth"}


def paper_options(model) -> dict:
    """``PAPER_OPTIONS``, with ``PAPER_TEXTURED_INVERSION`` for a textured ``model``."""
    textured = getattr(model.config.decoder, "texture_res", 0) > 0
    return {**PAPER_OPTIONS, **(PAPER_TEXTURED_INVERSION if textured else {})}
PAIR_GOALS = {"seconds": 2.0, "rerun_seconds": 0.3, "speedup": 8.0}
ERRORS_RTOL = 1e-6  # the defaults' median errors may exceed the paper's by this fraction (float noise)
"""Issue 21's goals for ``bench_pair`` (HoloLens with its shipped model, 2 cores)."""


def _pair_candidates(ctx: BenchContext):
    """``(sequence, candidate (ref, query) names, model path, features, noise px)`` of
    ``bench_pair``: the demo (its pair first, then ``assets/demo/pairs.csv``) without a
    dataset; else the draw of ``nerfels pairs DATASET --stride 2 --max-pairs 40 --seed 0``
    (stride 1 under 40 frames), spread over the sequence: every ``40 / N``-th first."""
    from nerfels.data.pairs import read_pairs_csv, search_pairs
    from nerfels.errors import ConfigError

    if ctx.dataset is None:
        from nerfels.data import open_sequence

        ref, query, assets = _demo_pair(ctx)  # renders the demo scene under the workdir once
        seq = open_sequence(ctx.workdir / "demo-scene")
        names = [(ref.name, query.name)] + [(p.ref, p.query) for p in read_pairs_csv(assets.pairs_csv)
                                            if (p.ref, p.query) != (ref.name, query.name)]
        model = ctx.model or assets.model
    else:
        if ctx.model is None:
            raise ConfigError("bench pair: --dataset needs --model MODEL.pt (a model trained on that sequence)")
        from nerfels.data import open_sequence

        seq = open_sequence(ctx.dataset)
        found = search_pairs(seq, stride=2 if len(seq) >= 40 else 1, max_pairs=40, seed=0, progress=False).pairs
        step = max(1, len(found) // max(ctx.pairs, 1))
        spread = list(range(0, len(found), step))
        names = [(found[i].ref, found[i].query) for i in spread + [i for i in range(len(found)) if i not in spread]]
        model = ctx.model
    if not names:
        raise ConfigError(f"bench pair: no pair of {ctx.dataset} has an overlap in [0.4, 0.8]")
    # tiny (tests): exact matches with 1 px of noise (SIFT finds too few on 160 x 120 frames)
    features, noise = ("gt", 1.0) if ctx.tiny else ("sift", 0.0)
    return seq, names, Path(model), features, noise


def _median(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else None


def bench_pair(ctx: BenchContext) -> dict:
    """Whole ``nerfels`` pairs (features, PnP, selection, inversion, bake, refinement) on
    ``pairs`` pairs of a sequence with its model (default: the demo's), with the defaults
    and with the ``paper`` preset, in one run (issue 21's goals, ``PAIR_GOALS``):
    ``seconds`` / ``stages`` the medians of a warm whole pair under the defaults,
    ``rerun_seconds`` the median re-solve of the same pair after a refinement option
    changed (``lambda_photo`` halved; the memos skip matching, PnP, inversion and bake),
    ``paper_seconds``, ``speedup = paper_seconds / seconds``, the median errors of both
    configurations (and PnP's) over the pairs both solved, ``meets`` per goal and, for a
    missed one, ``held_back_by``: the stage with the largest median share."""
    from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose
    from nerfels.methods import MethodContext, get_method
    from nerfels.methods.memo import InversionMemo, PnPMemo

    seq, names, model, features, noise = _pair_candidates(ctx)
    tiny = {"iters": 3, "inversion_iters": 2, "inversion_hypotheses": 2} if ctx.tiny else {}
    builds: list[float] = []
    cpu: list[float] = []  # the process's CPU seconds of the latest solve

    def solve(ref, query, options, inversion_memo=None, pnp_memo=None):
        t0 = time.perf_counter()
        method = get_method("nerfels", MethodContext(features=features, keypoint_noise_px=noise, model_path=model,
                                                     options={**tiny, **options}, inversion_memo=inversion_memo,
                                                     pnp_memo=pnp_memo))
        t1, c1 = time.perf_counter(), time.process_time()
        res = method.estimate(ref, query)
        builds.append(t1 - t0)
        cpu.append(time.process_time() - c1)
        return time.perf_counter() - t1, res, method

    def errors(res, ref, query) -> dict:
        T_gt = relative_pose(ref.T_world_cam, query.T_world_cam)
        t, r = pose_errors_np(res.T_query_ref, T_gt)
        return {"t_err_m": float(t), "r_err_deg": float(r)}

    ref0, query0 = seq.find_frame(names[0][0]), seq.find_frame(names[0][1])
    cold, _, first = solve(ref0, query0, dict(ctx.options))  # imports, first kernels, the model's first load
    paper_opts = paper_options(first.model)
    runs, failed = [], []
    for ref_name, query_name in names:
        if len(runs) >= ctx.pairs:
            break
        ref, query = seq.find_frame(ref_name), seq.find_frame(query_name)
        memo, pnp_memo = InversionMemo(), PnPMemo()
        seconds, res, method = solve(ref, query, dict(ctx.options), memo, pnp_memo)
        if res.status != "ok":
            failed.append({"pair": [ref_name, query_name], "reason": res.reason})
            continue
        changed = {**ctx.options, "lambda_photo": 0.5 * float(method.joint.lambda_photo)}
        cpu_seconds = cpu[-1]
        rerun, again, _ = solve(ref, query, changed, memo, pnp_memo)
        rerun_cpu = cpu[-1]
        paper_seconds, paper, _ = solve(ref, query, paper_opts)
        run = {"pair": [ref_name, query_name], "seconds": seconds, "stages": dict(res.seconds),
               "cpu_seconds": cpu_seconds, "rerun_cpu_seconds": rerun_cpu, "paper_cpu_seconds": cpu[-1],
               "n_nerfels": int(res.extras["n_selected"]), "iterations": int(res.extras["iterations"]),
               "rerun_seconds": rerun, "rerun_stages": dict(again.seconds),
               "rerun_reused": {"nerfels": int(again.extras.get("inversion_reused", 0)),
                                "bake": bool(again.extras.get("bake_reused", False))},
               "paper_seconds": paper_seconds, "paper_stages": dict(paper.seconds), "paper_status": paper.status,
               "pnp": errors(_pnp_estimate(res), ref, query), "defaults": errors(res, ref, query),
               "paper": errors(paper, ref, query) if paper.status == "ok" else None,
               "paper_iterations": int(paper.extras.get("iterations", 0))}
        runs.append(run)

    def stage_medians(key: str) -> dict:
        stages = sorted({k for r in runs for k in r[key]})
        return {k: _median([r[key].get(k) for r in runs]) for k in stages}

    out: dict = {"dataset": str(ctx.dataset) if ctx.dataset else "demo", "model": str(model), "features": features,
                 "resolution": [int(ref0.width), int(ref0.height)], "pairs_asked": ctx.pairs, "pairs": len(runs),
                 "pairs_tried": len(runs) + len(failed), "pnp_failed": failed, "cold_seconds": cold,
                 "build_seconds": _median(builds), "defaults_options": {**tiny, **ctx.options},
                 "paper_options": {**tiny, **paper_opts}, "rerun_option": "lambda_photo halved",
                 "goals": dict(PAIR_GOALS, errors="median t and R errors no worse than the paper preset's")}
    if not runs:
        return out
    both = [r for r in runs if r["paper"] is not None]
    out.update(
        seconds=_median([r["seconds"] for r in runs]), stages=stage_medians("stages"),
        rerun_seconds=_median([r["rerun_seconds"] for r in runs]), rerun_stages=stage_medians("rerun_stages"),
        paper_seconds=_median([r["paper_seconds"] for r in runs]), paper_stages=stage_medians("paper_stages"),
        errors={name: {"median_t_err_m": _median([r[name]["t_err_m"] for r in both]),
                       "median_r_err_deg": _median([r[name]["r_err_deg"] for r in both])}
                for name in ("pnp", "defaults", "paper")},
        errors_pairs=len(both), per_pair=runs,
        # the process's CPU seconds (all its threads): what a loaded machine's wall clock hides
        cpu_seconds=_median([r["cpu_seconds"] for r in runs]),
        rerun_cpu_seconds=_median([r["rerun_cpu_seconds"] for r in runs]),
        paper_cpu_seconds=_median([r["paper_cpu_seconds"] for r in runs]))
    out["speedup"] = out["paper_seconds"] / max(out["seconds"], 1e-12)
    e = out["errors"]
    # "no worse" up to float noise: the same configuration differs in the 8th digit between
    # two runs with 2 torch threads (reductions split differently)
    errors_ok = bool(both) and all(e["defaults"][k] <= e["paper"][k] * (1 + ERRORS_RTOL) + 1e-12
                                   for k in ("median_t_err_m", "median_r_err_deg"))
    out["meets"] = {"seconds": out["seconds"] <= PAIR_GOALS["seconds"],
                    "rerun_seconds": out["rerun_seconds"] <= PAIR_GOALS["rerun_seconds"],
                    "speedup": out["speedup"] >= PAIR_GOALS["speedup"], "errors": errors_ok}

    def largest(stages: dict, total: float) -> str:
        name = max(stages, key=lambda k: stages[k] or 0.0)
        return f"{name}: {stages[name]:.2f} of {total:.2f} s (median)"

    held = {}
    if not out["meets"]["seconds"]:
        held["seconds"] = largest(out["stages"], out["seconds"])
    if not out["meets"]["rerun_seconds"]:
        held["rerun_seconds"] = largest(out["rerun_stages"], out["rerun_seconds"])
    if not out["meets"]["speedup"]:  # what keeps the defaults from being 8x faster than the paper
        held["speedup"] = largest(out["stages"], out["seconds"])
    if not out["meets"]["errors"]:
        held["errors"] = "refine: the defaults' final poses (median errors above the paper preset's)"
    out["held_back_by"] = held
    return out


def _pnp_estimate(res):
    """``res`` with its initial (PnP) pose as its estimate: PnP's errors on the same pair."""
    import dataclasses

    return dataclasses.replace(res, T_query_ref=res.T_query_ref_init)


def bench_textured(ctx: BenchContext) -> dict:
    """The demo pair with the shipped textured model (``assets/demo/model.pt``: inversion
    preset ``depth`` + texture) against the ``cpu-mlp`` decoder it replaced
    (``assets/demo/model-cpu-mlp.pt``: the ``pair`` inversion), side by side in one run:
    stage seconds, the ratios, and issue 12's targets (inverting the Nerfels <= 2 s; the
    joint loop, bake + refine, at least as fast as the untextured baked path)."""
    ref, query, assets = _demo_pair(ctx)
    runs = {"textured": _pair_run(ctx, assets.model, ref, query),
            "cpu-mlp": _pair_run(ctx, assets.root / "model-cpu-mlp.pt", ref, query)}
    st = {k: r["stages"] for k, r in runs.items()}

    def joint(s):
        return s.get("bake", 0.0) + s.get("refine", 0.0)

    out = {**runs, "invert_seconds": st["textured"].get("invert"),
           "invert_speedup": st["cpu-mlp"].get("invert", float("nan")) / max(st["textured"].get("invert", 0.0), 1e-9),
           "joint_ratio": joint(st["textured"]) / max(joint(st["cpu-mlp"]), 1e-9),
           "target_invert_seconds": 2.0}
    out["meets_invert_target"] = bool(out["invert_seconds"] is not None and out["invert_seconds"] <= 2.0)
    out["meets_joint_target"] = bool(out["joint_ratio"] <= 1.0)
    return out


BENCHMARKS: dict[str, Callable[[BenchContext], dict]] = {
    "se3": bench_se3,
    "synth": bench_synth,
    "pairs": bench_pairs,
    "features": bench_features,
    "pnp": bench_pnp,
    "render": bench_render,
    "solver": bench_solver,
    "pair": bench_pair,
    "textured": bench_textured,
    "eval-backends": bench_eval_backends,
}


def available_benchmarks() -> dict[str, Callable[[BenchContext], dict]]:
    """``BENCHMARKS`` plus the benchmarks other installed packages add through the
    ``nerfels.benchmarks`` entry-point group (``nerfels_viz``: ``view``, the viewer's
    start and step redraw), which the core cannot import itself."""
    from importlib.metadata import entry_points

    out = dict(BENCHMARKS)
    for ep in sorted(entry_points(group="nerfels.benchmarks"), key=lambda e: e.name):
        out.setdefault(ep.name, ep.load())
    return out


def machine_info() -> dict:
    """What the numbers were measured on (they mean little without it)."""
    import torch

    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    return {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
            "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "opencv_threads": sys.modules["cv2"].getNumThreads() if "cv2" in sys.modules else None,
            "load_average_1_5_15": list(load) if load else None}


def run_benchmarks(names: list[str], dataset: Path | None = None, repeats: int = 3,
                   workdir: Path | None = None, progress: bool = True, tiny: bool = False,
                   model: Path | None = None, pairs: int = 5, pair: tuple[str, str] | None = None,
                   threads: int | None = 1, options: dict | None = None) -> dict:
    """Run the named benchmarks; returns ``{"machine": ..., "threads": ..., "results": {name: dict}}``
    (``tiny``, ``model``, ``pairs``, ``pair``, ``options``: ``BenchContext``'s).  ``threads``: torch's intra-op
    threads while the benchmarks run, and OpenCV's (SIFT features), as ``nerfels eval`` sets them
    (``nerfels.numerics.set_threads(..., opencv=True)``; restored after), recorded in the JSON with
    ``machine.torch_threads`` and ``machine.opencv_threads``; None leaves both settings."""
    from nerfels.progress import progress as progress_bar

    from nerfels.errors import ConfigError

    benchmarks = available_benchmarks()
    unknown = [n for n in names if n not in benchmarks]
    if unknown:
        raise ConfigError(f"unknown benchmark(s) {', '.join(unknown)}; available: {', '.join(benchmarks)}")
    if repeats < 1:
        raise ConfigError(f"repeats must be >= 1, got {repeats}")
    if isinstance(pairs, bool) or not isinstance(pairs, int) or pairs < 1:
        raise ConfigError(f"pairs must be an integer >= 1, got {pairs!r}")
    if model is not None and not Path(model).is_file():
        raise ConfigError(f"--model {model}: no such file")
    if "pair" in names and dataset is not None and model is None:  # before any benchmark runs
        raise ConfigError("bench pair: --dataset needs --model MODEL.pt (a model trained on that sequence)")
    from nerfels.numerics import restore_threads, set_threads

    before = None if threads is None else set_threads(threads, "--threads", opencv=True)
    try:
        return _run_benchmarks(benchmarks, names, dataset, repeats, workdir, progress, tiny, model, pairs, threads,
                               pair, dict(options or {}))
    finally:
        if before is not None:
            restore_threads(before)


def _run_benchmarks(benchmarks, names, dataset, repeats, workdir, progress, tiny, model, pairs, threads,
                    pair, options) -> dict:
    from nerfels.progress import progress as progress_bar

    with tempfile.TemporaryDirectory(prefix="nerfels-bench-") as tmp:
        ctx = BenchContext(dataset=dataset, repeats=repeats, workdir=Path(workdir or tmp), tiny=tiny,
                           model=None if model is None else Path(model), pairs=pairs,
                           pair=None if pair is None else (str(pair[0]), str(pair[1])), options=options)
        ctx.workdir.mkdir(parents=True, exist_ok=True)
        results = {}
        for name in progress_bar(names, desc="bench", unit="benchmark", disable=not progress):
            t0 = time.perf_counter()
            results[name] = benchmarks[name](ctx)
            results[name]["wall_seconds"] = time.perf_counter() - t0
    return {"machine": machine_info(), "threads": threads, "dataset": str(dataset) if dataset else None,
            "repeats": repeats,
            "model": None if model is None else str(model), "results": results}
