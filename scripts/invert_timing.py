"""Time the `depth` inversion (issue 12's speed goal) on held-out crops of a mined set:
the defaults and a few cheaper settings, one torch thread.

    python scripts/invert_timing.py assets/demo/model.pt runs/tex/demo.mined.npz [N]

Prints, per setting, the seconds for N (default 6) crops and the mean photometric error
on the reference crops after the texture fit.  docs/results.md §2.1 quotes it.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import torch


def main(argv: list[str]) -> int:
    from nerfels.eval.crossview import crop_of
    from nerfels.mining import MinedSet
    from nerfels.solve.inversion import InversionConfig, invert_nerfel
    from nerfels.train import load_model

    torch.set_num_threads(1)
    model, mined = load_model(argv[0]), MinedSet.load(argv[1])
    n = int(argv[2]) if len(argv) > 2 else 6
    rows = np.flatnonzero(mined.is_val)[:n]
    for kw in ({}, {"texture_iters": 0}, {"texture_res": 0}, {"iters": 8}, {"iters": 8, "n_coarse": 8},
               {"iters": 8, "ray_budget": 256}):
        cfg = InversionConfig.preset("depth", **kw)
        t = time.perf_counter()
        errs = [invert_nerfel(model.decoder, crop_of(mined, r), cfg, model.render_config).photometric_error
                for r in rows]
        print(f"{kw or 'defaults'}: {time.perf_counter() - t:.2f} s for {len(rows)}; "
              f"mean photometric error {np.mean(errs):.5f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
