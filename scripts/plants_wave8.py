"""Session 8's planted bugs (docs/testing.md, "Session 8"): realistic mistakes in the code
added or changed in sessions 5-7 (the one solver interface ``solve/problem.py`` and
``solve/solvers.py``, the PnP memo's keys, ``far_pose_support``, ``ball_vertices``,
``solve/information.py``, ``JointConfig.query_blur_match``, the refining methods'
presets, the ``fast`` preset's ``lm_gain_tol`` and gain-ratio damping), each with the
test files that cover it.

    python scripts/plant_bug.py --batch scripts/plants_wave8.py [--only SUBSTRING]

Each entry: ``(where, file, old text, new text, test files)``: the files that covered the
code when the plants were first run, then (the last in each list) this session's tests
of the missed bugs' classes (docs/testing.md, "Session 8": the "before" column ran
without them).
"""

PROB = "nerfels/solve/problem.py"
INV = "tests/solve/test_problem_invariants.py"  # session 8: the loop's invariants
PROBT = ["tests/solve/test_problem.py", "tests/solve/test_adding_a_solver.py", INV]
MEMO = "nerfels/methods/memo.py"
MEMOT = ["tests/methods/test_memo.py"]
CONF = "nerfels/pose/confidence.py"
CONFT = ["tests/pose/test_confidence.py", "tests/pose/test_far_support_scale.py"]
BAKED = "nerfels/render/baked.py"
BAKEDT = ["tests/render/test_baked.py"]
INFO = "nerfels/solve/information.py"
INFOT = ["tests/solve/test_information.py", "tests/solve/test_information_properties.py"]
JOINT = "nerfels/solve/joint.py"
BLURT = ["tests/solve/test_blur_match.py", "tests/solve/test_level_invariance.py"]
REF = "nerfels/methods/refine.py"
REFT = ["tests/methods/test_lm_options.py", "tests/solve/test_lm_damping.py"]
OPTIM = "nerfels/solve/optim.py"
LM = "nerfels/solve/lm.py"
DAMPT = ["tests/solve/test_lm_damping.py", "tests/solve/test_optim.py", INV]

PLANTS = [
    ("Stop: one update too many", PROB, "return updates >= self.iters or bool(solver.converged)",
     "return updates > self.iters or bool(solver.converged)", PROBT),
    ("LMSolver.reset forgets the earlier phases' rejections", PROB,
     "        self.rejected += self.lm.rejected\n        self.lm = LevenbergMarquardt(*self.settings)",
     "        self.lm = LevenbergMarquardt(*self.settings)", PROBT),
    ("Minimisation: stepped before the event", PROB,
     "        if emitter.due(k):\n            self._emit(k, ev, info)\n        problem.stepped(k, info)",
     "        problem.stepped(k, info)\n        if emitter.due(k):\n            self._emit(k, ev, info)", PROBT),
    ("AdamSolver skips project()", PROB,
     "        info = self.adam.step(list(grads), self.schedule.rates(k))\n        problem.project()",
     "        info = self.adam.step(list(grads), self.schedule.rates(k))", PROBT),
    ("pnp_key drops LiftConfig", MEMO, '"pnp": repr(stage.pnp_config), "lift": repr(stage.lift_config),',
     '"pnp": repr(stage.pnp_config),', MEMOT),
    ("support scale RMS over the outliers too", CONF, "inl = np.isfinite(e) & (e <= threshold_px)\n    if not inl.any():",
     "inl = np.isfinite(e)\n    if not inl.any():", CONFT),
    ("far candidates scored at the RANSAC threshold", CONF,
     # (first run on the code of 2026-12-24 02:38, ``scores = np.clip(1.0 - (err / scale) ** 2, ...)``;
     # main's ambiguity change of 03:00 scores the far candidates in one expression)
     "t_far[k:k + 256], X, xy, K) / scale) ** 2,", "t_far[k:k + 256], X, xy, K) / threshold_px) ** 2,", CONFT),
    ("ball_vertices: a cell's farthest point", BAKED, "torch.minimum(lo.abs(), hi.abs())) ** 2",
     "torch.maximum(lo.abs(), hi.abs())) ** 2", BAKEDT),
    ("information: camera centre Jacobian R not R^T", INFO, "F_c = np.concatenate([np.zeros((3, 3)), -R.T], 1)",
     "F_c = np.concatenate([np.zeros((3, 3)), -R], 1)", INFOT),
    ("blur match not redone at a new level", JOINT,
     "        self._match_query_blur(T)\n        if cfg.weighting == \"noise\":",
     "        if cfg.weighting == \"noise\":", BLURT),
    ("refining methods ignore the preset option", REF, "return JointConfig.preset(preset, **joint_kw),",
     "return JointConfig.preset(DEFAULT_PRESET, **joint_kw),", REFT),
    ("fast preset loses the gain-ratio damping", JOINT,
     '"lm_damping_rule": "gain-ratio", "lm_gain_tol": 1e-5}', '"lm_gain_tol": 1e-5}', DAMPT),
    ("lm_gain_tol absolute", OPTIM, "predicted < self.gain_tol * abs(cost):", "predicted < self.gain_tol:", DAMPT),
    ("gain ratio thresholds swapped", LM, "if gain_ratio > 0.75:", "if gain_ratio > 0.25:", DAMPT),
]
