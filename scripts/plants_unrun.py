"""The nine plants of ``scripts/plants_wave.py`` not run before session 7 (docs/testing.md,
"Session 7"), by name:

    python scripts/plant_bug.py --batch scripts/plants_unrun.py
"""

import importlib.util

_spec = importlib.util.spec_from_file_location("plants_wave", "scripts/plants_wave.py")
_wave = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_wave)

WANT = ["information sigma_r radians", "inversion key drops K_crop", "inversion key drops up",
        "inversion cache key not checked", "nearest_rigid transposed", "diagnose ratio inverted",
        "diagnose trace_t block", "capture keeps a stale result", "bake key drops the poses"]
PLANTS = [p for p in _wave.PLANTS if p[0] in WANT]
assert len(PLANTS) == len(WANT), [p[0] for p in PLANTS]
