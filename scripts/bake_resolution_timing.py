"""docs/results.md §3.25: CPU seconds of baking 6 textured HoloLens Nerfels (the model's
first 6 latents 1.5 m in front, ball vertices only) at 32^3 against 24^3 (and 16^3),
side by side in one process, one thread, 3 repeats.

    python scripts/bake_resolution_timing.py [MODEL.pt]
"""
import sys
import time

from nerfels.numerics import set_threads

set_threads(1)
import torch  # noqa: E402

from nerfels.render.baked import BakeConfig  # noqa: E402
from nerfels.solve.nerfel_patches import bake_nerfels  # noqa: E402
from nerfels.train import load_model  # noqa: E402

m = load_model(sys.argv[1] if len(sys.argv) > 1 else "assets/models/hololens-000/model.pt")
C = m.latents[:6].float()
T = torch.eye(4, dtype=torch.float64).repeat(6, 1, 1)
T[:, 2, 3] = 1.5
bake_nerfels(m.decoder, C, T, BakeConfig(resolution=16, radius=float(m.radius)))  # warm-up
for rep in range(3):
    for G in (32, 24, 16):
        c0 = time.process_time()
        bake_nerfels(m.decoder, C, T, BakeConfig(resolution=G, radius=float(m.radius)))
        print(rep, f"{G}^3", round(time.process_time() - c0, 3), flush=True)
