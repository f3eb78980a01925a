"""docs/results.md §3.21 item 3: CPU seconds of baking 6 textured HoloLens Nerfels at 32^3,
the whole grid against only ``ball_vertices``, side by side in one process, one thread.

    python scripts/bake_timing.py [MODEL.pt]
"""
import sys

from nerfels.numerics import set_threads; set_threads(1)
import time, torch
from nerfels.train import load_model
from nerfels.render.baked import BakeConfig, ball_vertices
import nerfels.render.baked as B
from nerfels.solve.nerfel_patches import bake_nerfels
m=load_model(sys.argv[1] if len(sys.argv) > 1 else "assets/models/hololens-000/model.pt")
C=m.latents[:6].float()
T=torch.eye(4,dtype=torch.float64).repeat(6,1,1); T[:,2,3]=1.5
orig = B.ball_vertices
for rep in range(3):
  for name in ("whole grid", "ball"):
    B.ball_vertices = (lambda G, device=None: torch.ones(G, G, G, dtype=torch.bool)) if name == "whole grid" else orig
    c0=time.process_time(); b=bake_nerfels(m.decoder, C, T, BakeConfig(resolution=32, radius=0.3)); print(rep, name, round(time.process_time()-c0, 3))
