"""Session 18's plants (docs/testing.md, "Session 18"), run as
``python scripts/plant_bug.py --batch scripts/plants_s18.py [--only SUBSTRING]``.

What session 17 added and no plant had tried: the N-cornered hat (``nerfels.eval.cornered_hat``,
``scripts/cornered_hat.py``); the regrid loop (``nerfels.solve.regrid``, ``RefineMethod._regrid``,
``choose_pixels``); the truth check (``nerfels.eval.truth``, the viewer's truth line,
``PnPMemo.solve``'s single flight); ``scripts/join_runs.py`` and ``scripts/translation_scale.py``;
user17's checks (``resources.model_file``, the API's keyword checks, ``coerce_option``'s booleans,
``NUMPY_FILE_ERRORS``, ``StageProgress``, ``check_output_file``).  An entry is ``(where, file,
old text, new text, test files)``, the test files with a ``-kEXPR`` where a few tests cover it.
(``Controller.stop``'s ``CLOSE_WAIT_S`` is ``plants_s17.py``'s row 31.)  No plant here can leave a
thread waiting forever (the single flight's ``pending.set()`` and ``del`` are not planted: a
waiter that never wakes holds the test process at exit, and the batch with it).
"""

HAT = "nerfels/eval/cornered_hat.py"
HAT_SCRIPT = "scripts/cornered_hat.py"
REGRID = "nerfels/solve/regrid.py"
REFINE = "nerfels/methods/refine.py"
TRUTH = "nerfels/eval/truth.py"
PANEL = "nerfels_viz/viser_app/panels/truth.py"
MEMO = "nerfels/methods/memo.py"
JOIN = "scripts/join_runs.py"
TSCALE = "scripts/translation_scale.py"
HAT_T = ["tests/eval/test_cornered_hat.py"]
HAT_SCRIPT_T = ["tests/test_cornered_hat_script.py"]
REGRID_T = ["tests/solve/test_regrid.py"]
REGRID_METHOD_T = ["tests/methods/test_regrid_method.py"]
TRUTH_T = ["tests/eval/test_truth.py", "-knot holo22"]
VIEW_TRUTH_T = ["tests/viz/test_viser_truth.py"]
MEMO_T = ["tests/methods/test_memo.py", "-kwaited"]
JOIN_T = ["tests/test_join_runs.py"]
TSCALE_T = ["tests/test_translation_scale.py"]
API_T = ["tests/test_api.py", "-kkeyword or initial_pose or shipped"]
COERCE_T = ["tests/methods/test_option_coercion.py"]
SAFE_T = ["tests/cli/test_safe_loading.py", "-kbroken"]
PROGRESS_T = ["tests/solve/test_events.py", "-kstage_progress"]
OUTPUT_T = ["tests/cli/test_solve.py", "-kcannot_be_written"]

PLANTS = [
    # ------------------------------------------------------------------ the cornered hat
    ("hat: a declared shared term's coefficient -1, not -2", HAT,
     "A[r, cols.index((x, y))] = -2.0", "A[r, cols.index((x, y))] = -1.0", HAT_T),
    ("hat: the robust covariance's polarisation over 2, not 4", HAT,
     "C[i, j] = C[j, i] = (var(xc[:, i] + xc[:, j]) - var(xc[:, i] - xc[:, j])) / 4",
     "C[i, j] = C[j, i] = (var(xc[:, i] + xc[:, j]) - var(xc[:, i] - xc[:, j])) / 2", HAT_T),
    ("hat: outlier_pairs' chi2 point on d + 1 dof (a wrong dof)", HAT,
     "bad |= m2 > chi2.ppf(level, d)", "bad |= m2 > chi2.ppf(level, d + 1)", HAT_T),
    ("hat: a signed sd's sign dropped (a negative variance shown positive)", HAT,
     "return np.sign(v) * np.sqrt(np.abs(v))", "return np.sqrt(np.abs(v))", HAT_T),
    ("hat: a signed total's sign dropped", HAT,
     "v = float(np.trace(self.covariances[name]))\n        return math.copysign(math.sqrt(abs(v)), v)",
     "v = float(np.trace(self.covariances[name]))\n        return math.sqrt(abs(v))", HAT_T),
    ("hat: the bootstrap interval at the 90% points, not the 95% ones", HAT,
     "[50 * (1 - level), 50 * (1 + level)]", "[100 * (1 - level), 100 * level]", HAT_T),
    ("hat: median_norm's negative eigenvalues taken as positive, not zero", HAT,
     "L = V * np.sqrt(w.clip(min=0.0))  # a square root", "L = V * np.sqrt(np.abs(w))  # a square root", HAT_T),
    ("hat: floor_ratio's denominator the mean of PnP's errors, not the median", HAT,
     "den = float(np.median(np.linalg.norm(np.asarray(d_pnp_truth", "den = float(np.mean(np.linalg.norm(np.asarray(d_pnp_truth",
     HAT_T),
    ("hat: required_scale's bracket never widened (a factor above 1 capped at 1)", HAT,
     "    while med(S_T + hi ** 2 * S_P) < target:  # goal > 1: the factor may exceed 1\n        hi *= 2",
     "    while False:  # goal > 1: the factor may exceed 1\n        hi *= 2", HAT_T),
    ("hat: combine ignores the declared cross terms", HAT,
     "        if x in use and y in use:\n            i, j = use.index(x), use.index(y)",
     "        if False:\n            i, j = use.index(x), use.index(y)", HAT_T),
    ("hat: the tangent basis from the axis most aligned with the direction", HAT,
     "a = np.eye(3)[np.argmin(np.abs(u), axis=-1)]", "a = np.eye(3)[np.argmax(np.abs(u), axis=-1)]", HAT_T),
    ("hat: rotation coordinates as the right (reference-frame) twist", HAT,
     "Rotation.from_matrix(R @ np.swapaxes(R_centre, -1, -2))", "Rotation.from_matrix(np.swapaxes(R_centre, -1, -2) @ R)",
     HAT_T),
    ("cornered_hat.py: a failed pair's pose kept as an estimate", HAT_SCRIPT,
     'for r in recs if r["status"] == "ok" and r.get("T_query_ref") is not None}',
     'for r in recs if r.get("T_query_ref") is not None}', HAT_SCRIPT_T),
    ("cornered_hat.py: the truth as the inverse relative pose", HAT_SCRIPT,
     "relative_pose(nearest_rigid(seq[p[0]].T_world_cam), nearest_rigid(seq[p[1]].T_world_cam))",
     "relative_pose(nearest_rigid(seq[p[1]].T_world_cam), nearest_rigid(seq[p[0]].T_world_cam))", HAT_SCRIPT_T),
    ("cornered_hat.py: the combination at a pair weighted with that pair's own error", HAT_SCRIPT,
     "        keep = good & (np.arange(n) != i)", "        keep = good", HAT_SCRIPT_T),
    ("cornered_hat.py: the combination's weights from the untrimmed fit", HAT_SCRIPT,
     "    good = ~ch.outlier_pairs(coords)  # the weights from the trimmed fit",
     "    good = np.ones(n, bool)  # the weights from the trimmed fit", HAT_SCRIPT_T),
    # ------------------------------------------------------------------ regrid
    ("regrid: converged when either the rotation or the translation is within its tolerance", REGRID,
     "elif dr < tol_r and dt < tol_t:", "elif dr < tol_r or dt < tol_t:", REGRID_T),
    ("regrid: a round's own cost at its start scored at its end (a rise never seen)", REGRID,
     "c0 = pose_cost(problem, T_prev, sigma).total", "c0 = pose_cost(problem, T, sigma).total", REGRID_T),
    ("regrid: a cost rise keeps the round's end", REGRID,
     'if stop in ("fallback", "cost rose"):', 'if stop == "fallback":', REGRID_T),
    ("regrid: the ends not remembered (no cycle ever seen)", REGRID,
     "        ends.append(T)\n", "", REGRID_T),
    ("regrid: the method's loss_initial the last round's, not the first solve's", REFINE,
     "loss_initial=first.loss_initial,", "loss_initial=res.loss_initial,", REGRID_METHOD_T),
    ("regrid: the method's iterations without the rounds'", REFINE,
     "            iters += out.iterations\n", "", REGRID_METHOD_T),
    ("regrid: a round run coarse to fine without its blurred level inputs", REFINE,
     "        if self.joint.blur_sigmas:\n            stage = JointRefinement(",
     "        if False:\n            stage = JointRefinement(", REGRID_METHOD_T),
    ("regrid: a round's keypoint scale measured at its start, not at PnP's own pose", REFINE,
     "st_r = dataclasses.replace(st, pnp=dataclasses.replace(st.pnp, T_query_ref=T_start),\n"
     "                                       T_query_ref_pnp=st.pnp_pose)",
     "st_r = dataclasses.replace(st, pnp=dataclasses.replace(st.pnp, T_query_ref=T_start))", REGRID_METHOD_T),
    ("regrid: the splat's neighbour choice kept across choose_pixels", "nerfels/solve/splat.py",
     "        self._index = self._index_uv = None\n        self.inside = inside_bilinear(",
     "        self.inside = inside_bilinear(", REGRID_T),
    # ------------------------------------------------------------------ the truth check
    ("truth: the verdict's chi2 point on 6 dof (the depth check's), not the fit's", TRUTH,
     'verdict="disputed" if x > chi2_point(floor.dof, config.level) else "consistent"',
     'verdict="disputed" if x > chi2_point(6, config.level) else "consistent"', TRUTH_T),
    ("truth: the p-value before chi2_scale", TRUTH,
     "p=float(chi2_dist.sf(x, floor.dof))", "p=float(chi2_dist.sf(floor.chi2, floor.dof))", TRUTH_T),
    ("truth: auto takes PnP's inliers without depth", TRUTH,
     'mode = "pnp" if inliers is not None and has_depth else "truth"', 'mode = "pnp" if inliers is not None else "truth"',
     TRUTH_T),
    ("truth: exactly min_matches inliers read unknown", TRUTH,
     "    if k < config.min_matches:\n        why", "    if k <= config.min_matches:\n        why", TRUTH_T),
    ("truth: the depth check's n counts residuals (2 a match), not matches", TRUTH,
     'n=fit.n if fit.kind == "epipolar" else fit.n // 2', "n=fit.n", TRUTH_T),
    ("truth: the depth check's distance in metres, labelled cm", TRUTH,
     "t_cm=100.0 * floor.t_m if t_cm", "t_cm=floor.t_m if t_cm", TRUTH_T),
    ("truth: the summary's medians over every pair, unknowns included", TRUTH,
     'decided = [c for c in checks if c["verdict"] != "unknown"]\n        s = ',
     "decided = list(checks)\n        s = ", TRUTH_T),
    ("truth line: the check's keypoint noise 0 whatever the field says", PANEL,
     "options=dict(options), keypoint_noise_px=noise,", "options=dict(options), keypoint_noise_px=0.0,", VIEW_TRUTH_T),
    ("memo: every caller computes the key (no single flight)", MEMO,
     "                pending = self._pending.get(key)\n                if pending is None:",
     "                pending = None\n                if pending is None:", MEMO_T),
    # ------------------------------------------------------------------ the scripts
    ("join_runs: parts of different datasets joined", JOIN,
     "        if part.get(\"dataset\") != first.get(\"dataset\"):", "        if False:", JOIN_T),
    ("join_runs: --ignore not honoured", JOIN,
     'skip = {"nerfels_version"} | ignore', 'skip = {"nerfels_version"}', JOIN_T),
    ("translation_scale: the truth as the inverse relative pose", TSCALE,
     'T_gt = relative_pose(seq[rec["ref"]].T_world_cam, seq[rec["query"]].T_world_cam)',
     'T_gt = relative_pose(seq[rec["query"]].T_world_cam, seq[rec["ref"]].T_world_cam)', TSCALE_T),
    ("translation_scale: failed pairs counted", TSCALE,
     '        if rec.get("status") != "ok":\n            continue\n', "", TSCALE_T),
    ("translation_scale: the projection over the two lengths' product, not the truth's length squared", TSCALE,
     "float(t @ tg) / ng**2", "float(t @ tg) / (n * ng)", TSCALE_T),
    # ------------------------------------------------------------------ user17's checks
    ("model_file: a shipped name wins over the user's own file", "nerfels/resources.py",
     "if path.exists() or path.name != str(value):", "if path.name != str(value):", API_T),
    ("api: a bool taken as a seed", "nerfels/api.py",
     "if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):",
     "if not isinstance(seed, numbers.Integral):", API_T),
    ("coerce_option: a bool taken as a number", "nerfels/methods/options.py",
     "        if _is_boolean(value):  # not a number", "        if False:  # not a number", COERCE_T),
    ("NUMPY_FILE_ERRORS: a truncated file's zlib.error not one of them", "nerfels/errors.py",
     "KeyError, EOFError, zipfile.BadZipFile,\n                                                       zlib.error)",
     "KeyError, EOFError, zipfile.BadZipFile)", SAFE_T),
    ("StageProgress: the refine bar's total the budget, not budget + 1", "nerfels/solve/events.py",
     "progress(total=None if iters is None else iters + 1,", "progress(total=None if iters is None else iters,",
     PROGRESS_T),
    ("check_output_file: a missing folder not refused", "nerfels/cli/_args.py",
     "    if not path.parent.is_dir():\n        raise ConfigError(f\"{flag} {value}: folder",
     "    if False:\n        raise ConfigError(f\"{flag} {value}: folder", OUTPUT_T),
]
