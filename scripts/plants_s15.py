"""Session 15's planted bugs (docs/testing.md, "Session 15"): realistic one-line mistakes in the
numeric code sessions 12-14 added that no earlier plant covers: supersampling's ray grid
(``data/synth.py``'s ``subpixel_offsets``, ``subpixel_directions``, ``render_frame``, and the
demo scene's reading of an older scene.json), the secant Jacobian (``solve/lm.py``'s
``central_differences``, ``JointOptimizer._terms``' secant of the observed colours), the smoothed
acceptance (``JointOptimizer._smoothed_terms``, the best iterate on the smoothed cost, the
LM solver's reuse of an accepted trial's stencil), the coverage selection's cap and spacing
(``solve/selection.py``), the pose-file start (``methods/pnp.py``'s ``read_start_file``) and the
thread restoration of ``tests/conftest.py`` / ``tests/helpers.py``.  Each with the test files
that cover its code.

    python scripts/plant_bug.py --batch scripts/plants_s15.py [--only SUBSTRING]

Each entry: ``(where, file, old text, new text, test files)``.
"""

SYN = "nerfels/data/synth.py"
SYNT = ["tests/data/test_synth.py"]
DEMO = "nerfels/data/demo.py"
DEMOT = ["tests/data/test_demo_scene.py"]
LM = "nerfels/solve/lm.py"
JOINT = "nerfels/solve/joint.py"
PROBLEM = "nerfels/solve/problem.py"
SECT = ["tests/solve/test_information_secant.py", "tests/solve/test_smoothed_acceptance.py"]
SMOOT = ["tests/solve/test_smoothed_acceptance.py"]
SEL = "nerfels/solve/selection.py"
SELT = ["tests/solve/test_coverage_selection.py", "tests/solve/test_selection.py"]
PNP = "nerfels/methods/pnp.py"
STARTT = ["tests/cli/test_start_file.py", "tests/methods/test_start_sha256.py"]
THREADT = ["tests/test_thread_state.py"]

PLANTS = [
    # ------------------------------------------------------------------ supersampling's ray grid
    ("supersample: the sub-pixel grid not centred on the pixel centre", SYN,
     "k = (np.arange(n) + 0.5) / n - 0.5", "k = np.arange(n) / n - 0.5", SYNT),
    ("supersample: the colour summed over N rays divided by N, not N^2", SYN,
     "colors /= int(supersample) ** 2", "colors /= int(supersample)", SYNT),
    ("supersample: the centre ray's colour left in the sub-pixel sum", SYN,
     "colors = np.zeros_like(colors)", "colors = colors.copy()", SYNT),
    ("supersample: the sub-pixel offsets through K^-T, not K^-1", SYN,
     "K_inv = np.linalg.inv(K)", "K_inv = np.linalg.inv(K).T", SYNT),
    ("supersample: depth and normals of the last sub-pixel ray, not the centre's", SYN,
     "colors += _cast_from_point(scene, origin, R @ d_cam)[3]",
     "face, t, normals, sub = _cast_from_point(scene, origin, R @ d_cam)\n            colors += sub", SYNT),
    ("demo: a scene.json written before supersample existed not read as point-sampled", DEMO,
     'cached_config = {"supersample": 1, **cached["config"]}', 'cached_config = {**cached["config"]}', DEMOT),
    # ------------------------------------------------------------------ the secant Jacobian
    ("secant: central differences over h, not 2h", LM,
     "cols.append([(a - b) / (2 * h) for a, b in zip(plus, minus)])",
     "cols.append([(a - b) / h for a, b in zip(plus, minus)])", SECT),
    ("secant: the observed colours' slope added, not subtracted", JOINT,
     "J_e = J_e - J_obs", "J_e = J_e + J_obs", SECT),
    ("secant: the keypoints' secant replaced by their exact Jacobian", JOINT,
     "                J_r, = central_differences(lambda Tx: (self.camera.project(transform_points(Tx, self.points))[0],),\n"
     "                                           T, fd_step)  # [M, 2, 6]",
     "                J_r = reprojection_jacobian(T, self.points, self.camera)[1]", SECT),
    # ------------------------------------------------------------------ the smoothed acceptance
    ("smoothed: the cost averaged over the +h half of the stencil only", JOINT,
     "return terms, blocks, sum(costs) / len(costs)", "return terms, blocks, sum(costs[:6]) / 6", SMOOT),
    ("smoothed: the best iterate chosen on the exact cost", JOINT,
     "if not reason and total < self._best[0]:", 'if not reason and values["total"] < self._best[0]:', SMOOT),
    ("smoothed: an accepted trial's stencil Jacobian thrown away (re-rendered)", PROBLEM,
     "self._ev, self._has_J = candidate[1], bool(candidate[1].has_jacobian)",
     "self._ev, self._has_J = candidate[1], False", SMOOT + ["tests/solve/test_problem_invariants.py"]),
    # ------------------------------------------------------------------ the coverage selection
    ("coverage: one centre more than n_select", SEL,
     "if len(chosen) == config.n_select:", "if len(chosen) > config.n_select:",
     SELT + ["tests/methods/test_coverage_methods.py"]),
    ("coverage: min_spacing=0 taken as a spacing of 0, not the automatic one", SEL,
     "self.min_spacing if self.min_spacing > 0 else", "self.min_spacing if self.min_spacing >= 0 else", SELT),
    ("coverage: the candidate cells as wide as the spacing, not half", SEL,
     "c = max(1, int(np.floor(spacing / 2)))", "c = max(1, int(np.floor(spacing)))", SELT),
    # ------------------------------------------------------------------ the pose-file start
    ("start file: a pair of any status but failed taken as ok", PNP,
     'if rec.get("status") != "ok":', 'if rec.get("status") == "failed":', STARTT),
    ("start file: the text form's 16 numbers read column-major", PNP,
     "_start_matrix(np.reshape(values, (4, 4)), f\"--start {path}: the matrix\")",
     "_start_matrix(np.reshape(values, (4, 4)).T, f\"--start {path}: the matrix\")", STARTT),
    # ------------------------------------------------------------------ the thread restoration
    ("threads: after a test only torch's count put back, not the variables", "tests/conftest.py",
     "    yield\n    set_threads(1)", "    yield\n    import torch\n\n    torch.set_num_threads(1)", THREADT),
    ("threads: torch_threads restores the count only when the block ends normally", "tests/helpers.py",
     "    try:\n        yield\n    finally:\n        torch.set_num_threads(before)",
     "    yield\n    torch.set_num_threads(before)", THREADT),
    ("threads: the session's one thread not set before the first fixture", "tests/conftest.py",
     "before = set_threads(1)  # torch", "before = {\"environ\": {}}  # torch", THREADT),
]
