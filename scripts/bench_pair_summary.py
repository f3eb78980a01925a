"""The figures of a `nerfels bench pair` JSON (docs/results.md §3.21): wall and CPU
seconds of the candidate, its re-run and the paper preset, stages, errors, goals.

    python scripts/bench_pair_summary.py BENCH.json [...]
"""
import json
import sys

for path in sys.argv[1:]:
    d = json.load(open(path))["results"]["pair"]
    r = d["per_pair"][0] if d.get("per_pair") else {}
    print(f"{path}: options {d['defaults_options']}; pairs {d['pairs']} {[p['pair'] for p in d.get('per_pair', [])]}")
    for k in ("seconds", "cpu_seconds", "rerun_seconds", "rerun_cpu_seconds", "paper_seconds", "paper_cpu_seconds",
              "speedup"):
        print(f"  {k}: {d.get(k):.3f}")
    print(f"  CPU speedup: {d['paper_cpu_seconds'] / d['cpu_seconds']:.2f}")
    for k in ("stages", "rerun_stages", "paper_stages"):
        print(f"  {k}: " + ", ".join(f"{s} {v:.2f}" for s, v in d[k].items()))
    for name, e in d["errors"].items():
        print(f"  errors {name}: {100 * e['median_t_err_m']:.3f} cm / {e['median_r_err_deg']:.4f} deg")
    print(f"  iterations {r.get('iterations')} (paper {r.get('paper_iterations')}), rerun reused {r.get('rerun_reused')}")
    print(f"  meets {d.get('meets')}; held back by {d.get('held_back_by')}; load {json.load(open(path))['machine']['load_average_1_5_15']}")
