"""The defaults' part of ``nerfels bench pair`` alone, for counting what it costs in any tree
(docs/results.md §3.85, session 20): run with ``PYTHONPATH=<tree>`` so that the ``nerfels``
measured is that tree's, whatever commit it is at (``nerfels.bench``'s pair benchmark has
not changed since session 16's 6f18d38).

It sets the process up as ``nerfels bench pair`` does (glibc's allocator through the
console script's ``tune_allocator``, the benchmark registry with its entry points loaded,
one torch thread), takes the bench's pairs (``nerfels.bench._pair_candidates``), solves the
first as the bench's cold call, then the first ``--pairs`` pairs PnP solves with the
defaults (each with fresh memos, as the bench) and their re-run (``lambda_photo`` halved);
the ``paper`` configuration is left out.  Per warm solve it writes the wall and CPU
seconds, the stage seconds and the pose, and with:

- ``--cprofile``: the Python function-call counts of the warm solves (deterministic:
  ``calls.json``, ``{function: [calls, own seconds, cumulative seconds]}``; ``--stage invert``:
  inside that stage only);
- ``--callgrind LIB``: the callgrind client requests of ``LIB`` (a tiny C library:
  ``cg_start`` / ``cg_stop`` / ``cg_dump``) start instrumentation before the warm solves
  and dump one profile per solve (``valgrind --tool=callgrind --instr-atstart=no``), so
  that imports and the cold call are not counted.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import re
import sys
import time
from pathlib import Path


def process_state() -> dict:
    """What the process runs with besides the code (to rule it out as the cause): the
    environment's numerics and allocator variables, thread counts, torch's flags, the
    live threads, the modules loaded and the resident set."""
    import os
    import threading

    import torch

    keys = ("OMP", "MKL", "OPENBLAS", "ATEN", "MALLOC", "KMP", "NERFELS", "PYTHON", "CUDA", "TORCH")
    cv2 = sys.modules.get("cv2")
    status = Path("/proc/self/status").read_text()
    return {"environ": {k: v for k, v in sorted(os.environ.items()) if k.startswith(keys)},
            "torch_threads": torch.get_num_threads(), "torch_interop_threads": torch.get_num_interop_threads(),
            "cv2_threads": None if cv2 is None else cv2.getNumThreads(),
            "torch_flags": {"deterministic": torch.are_deterministic_algorithms_enabled(),
                            "grad": torch.is_grad_enabled(), "cpu_capability": torch.backends.cpu.get_cpu_capability(),
                            "mkldnn": torch.backends.mkldnn.enabled, "dtype": str(torch.get_default_dtype()),
                            "anomaly": torch.is_anomaly_enabled()},
            "threads": sorted(t.name for t in threading.enumerate()),
            "os_threads": int(re.search(r"Threads:\s+(\d+)", status).group(1)),
            "vm_rss_kb": int(re.search(r"VmRSS:\s+(\d+)", status).group(1)),
            "vm_hwm_kb": int(re.search(r"VmHWM:\s+(\d+)", status).group(1)),
            "modules": len(sys.modules), "module_names": sorted(sys.modules)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", default="../shared/data/hololens-000")
    p.add_argument("--model", default="assets/models/hololens-000/model.pt")
    p.add_argument("--pairs", type=int, default=3)
    p.add_argument("--no-rerun", action="store_true", help="leave the re-runs out")
    p.add_argument("--cprofile", action="store_true")
    p.add_argument("--stage", metavar="NAME",
                   help="with --cprofile: count only inside this stage of PatchStage.timed (invert, bake)")
    p.add_argument("--callgrind", metavar="LIB")
    p.add_argument("--out", required=True, help="a JSON file")
    args = p.parse_args(argv)

    from nerfels.cli._allocator import tune_allocator

    tune_allocator()  # as the console script does before any command
    from nerfels.bench import BenchContext, _pair_candidates, available_benchmarks
    from nerfels.numerics import set_threads

    available_benchmarks()  # the registry `nerfels bench` builds (loads nerfels_viz's entry point)
    set_threads(1, "--threads")  # the bench's default
    import numpy as np
    import torch

    from nerfels.methods import MethodContext, get_method
    from nerfels.methods.memo import InversionMemo, PnPMemo

    cg = None
    if args.callgrind:
        cg = ctypes.CDLL(args.callgrind)
        cg.cg_dump.argtypes = [ctypes.c_char_p]
    ctx = BenchContext(dataset=Path(args.dataset), repeats=3, workdir=Path("."), model=Path(args.model),
                       pairs=args.pairs)
    seq, names, model, features, noise = _pair_candidates(ctx)

    def solve(ref, query, options, memo=None, pnp_memo=None, label=None):
        method = get_method("nerfels", MethodContext(features=features, keypoint_noise_px=noise, model_path=model,
                                                     options=options, inversion_memo=memo, pnp_memo=pnp_memo))
        if cg is not None and label:
            cg.cg_start()
        t0, c0 = time.perf_counter(), time.process_time()
        res = method.estimate(ref, query)
        t1, c1 = time.perf_counter(), time.process_time()
        if cg is not None and label:
            cg.cg_dump(label.encode())
            cg.cg_stop()
        return {"seconds": t1 - t0, "cpu_seconds": c1 - c0, "stages": {k: float(v) for k, v in res.seconds.items()},
                "status": res.status, "T_query_ref": None if res.T_query_ref is None else
                np.asarray(res.T_query_ref).tolist()}, res, method

    t0 = time.perf_counter()
    cold, _, _ = solve(seq.find_frame(names[0][0]), seq.find_frame(names[0][1]), {})
    prof = stage_prof = None
    if args.cprofile:
        import cProfile

        prof = cProfile.Profile()
        if args.stage:  # profile only inside the named stage: the solve's own enable/disable are skipped
            from contextlib import contextmanager

            from nerfels.methods.refine import PatchStage

            timed, stage_prof, prof = PatchStage.timed, prof, None

            @contextmanager
            def profiled(self, name):
                with timed(self, name):
                    if name == args.stage:
                        stage_prof.enable()
                    try:
                        yield
                    finally:
                        if name == args.stage:
                            stage_prof.disable()

            PatchStage.timed = profiled
    runs = []
    for ref_name, query_name in names:
        if len(runs) >= args.pairs:
            break
        ref, query = seq.find_frame(ref_name), seq.find_frame(query_name)
        memo, pnp_memo = InversionMemo(), PnPMemo()
        if prof is not None:
            prof.enable()
        run, res, method = solve(ref, query, {}, memo, pnp_memo, label=f"defaults {ref_name}-{query_name}")
        if prof is not None:
            prof.disable()
        if res.status != "ok":
            continue
        run["pair"] = [ref_name, query_name]
        if not args.no_rerun:
            if prof is not None:
                prof.enable()
            run["rerun"], _, _ = solve(ref, query, {"lambda_photo": 0.5 * float(method.joint.lambda_photo)}, memo,
                                       pnp_memo, label=f"rerun {ref_name}-{query_name}")
            if prof is not None:
                prof.disable()
        runs.append(run)
    out = {"tree": sys.modules["nerfels"].__file__, "torch_threads": torch.get_num_threads(), "cold": cold,
           "runs": runs, "wall_seconds": time.perf_counter() - t0, "state": process_state()}
    Path(args.out).write_text(json.dumps(out, indent=1))
    prof = stage_prof if args.cprofile and args.stage else prof
    if prof is not None:
        import pstats

        st = pstats.Stats(prof)
        st.sort_stats("tottime").print_stats(25)
        calls = {f"{Path(f).name}:{line}:{fn}": [nc, tt, ct] for (f, line, fn), (cc, nc, tt, ct, _) in st.stats.items()}
        Path(args.out).with_suffix(".calls.json").write_text(json.dumps(calls, indent=0, sort_keys=True))
    print(f"wrote {args.out}: " + ", ".join(f"{r['seconds']:.3f} s ({r['cpu_seconds']:.3f} CPU)" for r in runs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
