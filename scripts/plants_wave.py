"""Issue 24's second planted-bug campaign (docs/testing.md, "The catch table"): realistic
mistakes in the code of the recent waves, each with the test files that should catch it.

    python scripts/plant_bug.py --batch scripts/plants_wave.py [--only SUBSTRING]

Each entry: ``(where, file, old text, new text, test files)``; old and new may be tuples
(one mistake made in several places of the file).
"""

D = "nerfels/methods/direct.py"
DT = ["tests/methods/test_direct_method.py", "tests/methods/test_direct_properties.py"]
INF = "nerfels/solve/information.py"
INFT = ["tests/solve/test_information.py", "tests/solve/test_information_properties.py"]
CONF = "nerfels/pose/confidence.py"
CONFT = ["tests/pose/test_confidence.py"]
MEMO = "nerfels/methods/memo.py"
MEMOT = ["tests/methods/test_memo.py", "tests/methods/test_inversion_memo.py"]
IC = "nerfels/eval/inversion_cache.py"
ICT = ["tests/eval/test_inversion_cache.py"]
NP = "nerfels/geometry/numpy_ops.py"
NPT = ["tests/geometry/test_se3.py", "tests/test_numerics.py"]
PNP = "nerfels/methods/pnp.py"
STARTT = ["tests/methods/test_start.py"]
MET = "nerfels/eval/metrics.py"
METT = ["tests/eval/test_metrics.py", "tests/eval/test_metrics_properties.py"]
REP = "nerfels/eval/report.py"
REPT = ["tests/eval/test_report.py", "tests/eval/test_report_deltas.py", "tests/eval/test_report_properties.py"]
PAIRS = "nerfels/data/pairs.py"
PAIRST = ["tests/data/test_pairs.py"]
PROG = "nerfels/progress.py"
PROGT = ["tests/test_progress.py"]
DIAG = "nerfels/cli/diagnose.py"
DIAGT = ["tests/cli/test_diagnose.py"]
API = "nerfels/api.py"
APIT = ["tests/test_api.py"]
ST = "nerfels/methods/stages.py"
STT = ["tests/methods/test_stages.py", "tests/cli/test_diagnose.py"]

PLANTS = [
    # ---- methods/direct.py
    ("direct level_K", D, "[0.0, s, s / 2 - 0.5]", "[0.0, s, s - 0.5]", DT),
    ("direct projection fy", D, "v = K[1, 1] * y / zs + K[1, 2]\n    value, gu", "v = K[0, 0] * y / zs + K[1, 2]\n    value, gu", DT),
    ("direct photometric J fy", D, "(gu * K[0, 1] + gv * K[1, 1]) / zs", "(gu * K[0, 1] + gv * K[0, 0]) / zs", DT),
    ("direct photometric J sign", D, "cols = [np.cross(p, gp), gp]", "cols = [np.cross(gp, p), gp]", DT),
    ("direct J gain dropped", D, "cols += [(-gain * level.ref_values)[:, None]", "cols += [(-level.ref_values)[:, None]", DT),
    ("direct photo mean over valid", D, "photo = float(rho.sum() / M)", "photo = float(rho.sum() / max(int(valid.sum()), 1))", DT),
    ("direct weight sigma not squared", D, "wv = np.where(valid, w, 0.0) / (M * sigma**2)", "wv = np.where(valid, w, 0.0) / (M * sigma)", DT),
    ("direct reproj lambda dropped", D, "reproj = float(cfg.lambda_reprojection * (c2 * np.log1p(se / c2)).sum() / N)", "reproj = float((c2 * np.log1p(se / c2)).sum() / N)", DT),
    ("direct reproj IRLS weight", D, "/ (1.0 + se / c2)  # [N]", "/ (1.0 + se)  # [N]", DT),
    ("direct MAD factor dropped", D, "s2 = max(1.4826 * float(np.median(np.abs(r))), floor) ** 2", "s2 = max(float(np.median(np.abs(r))), floor) ** 2", DT),
    ("direct huber value", D, "np.where(s <= k2, s, 2 * config.huber_k * root - k2)", "np.where(s <= k2, s, config.huber_k * root - k2)", DT),
    ("direct bilinear inside W/H", D, "(u <= W - 1) & (v >= 0) & (v <= H - 1)", "(u <= H - 1) & (v >= 0) & (v <= W - 1)", DT),
    ("direct depth edge absolute", D, "<= config.depth_edge * dz  # NaN", "<= config.depth_edge  # NaN", DT),
    ("direct brightness offset", D, "float(o.mean() - gain * c.mean())])", "float(o.mean() - c.mean())])", DT),
    ("direct lift row/col", D, "np.stack([xy[:, 0], xy[:, 1], np.ones(len(xy))])", "np.stack([xy[:, 1], xy[:, 0], np.ones(len(xy))])", DT),
    ("direct patch origin x/y", D, "origin.append([cu + off[0], cv + off[0]])", "origin.append([cv + off[0], cu + off[0]])", DT + ["tests/methods/test_evidence_events.py"]),
    # ---- solve/information.py
    ("information shift sign", INF, "shift = -H_plus @ gradient", "shift = H_plus @ gradient", INFT),
    ("information dt/dxi sign", INF, "F_t = np.concatenate([-_hat(t), np.eye(3)], 1)", "F_t = np.concatenate([_hat(t), np.eye(3)], 1)", INFT),
    ("information centre frame", INF, "F_c = np.concatenate([np.zeros((3, 3)), -R.T], 1)", "F_c = np.concatenate([np.zeros((3, 3)), -R], 1)", INFT),
    ("information sigma_r radians", INF, "sigma_r_deg=np.degrees(np.sqrt(var_r))", "sigma_r_deg=np.sqrt(var_r)", INFT),
    ("information fisher sigma not squared", INF, "F = H1 / scale[name] ** 2", "F = H1 / scale[name]", INFT),
    ("information gradient factor 2", INF, "return (2 * g).numpy(), (2 * H).numpy()", "return g.numpy(), (2 * H).numpy()", INFT),
    ("information slices axes swapped", INF, "enumerate(orad if j < 3 else ot)", "enumerate(ot if j < 3 else orad)", INFT),
    ("information twist deg/rad", INF, "xi[:3] = np.degrees(xi[:3])", "xi[:3] = np.radians(xi[:3])", INFT),
    ("information pinv unscaled", INF, "A_plus = inv * s[:, None] * s[None, :]", "A_plus = inv", INFT),
    ("information joint drops a term", INF, "joint_g + g, joint_H + H, joint_F + F, joint_c + c, joint_n + n", "joint_g + g, joint_H + H, joint_F, joint_c + c, joint_n + n", INFT),
    # ---- pose/confidence.py
    ("confidence rows by width", CONF, "v = np.floor((xy[:, 1] + 0.5) * rows / height)", "v = np.floor((xy[:, 1] + 0.5) * rows / width)", CONFT),
    ("confidence cell edge", CONF, "inside = (u >= 0) & (u < cols)", "inside = (u >= 0) & (u <= cols)", CONFT),
    ("confidence min_inliers <=", CONF, "if c.n_inliers < self.min_inliers:", "if c.n_inliers <= self.min_inliers:", CONFT),
    ("confidence depth row/column", CONF, "z = points_ref @ T_query_ref[2, :3] + T_query_ref[2, 3]", "z = points_ref @ T_query_ref[:3, 2] + T_query_ref[2, 3]", CONFT),
    ("confidence hull of all matches", CONF, "hull_fraction=convex_hull_area(xy_in)", "hull_fraction=convex_hull_area(np.asarray(xy_query, np.float64))", CONFT),
    ("confidence margin <=", CONF, "c.margin < self.min_margin:", "c.margin <= self.min_margin:", CONFT),
    # ---- methods/memo.py, eval/inversion_cache.py, inversion key
    # The seed reaches the PnP key twice: as "seed" and through the matches key's RNG state
    # (solve's rng is seeded from it); dropping one alone changes no key (an equivalent
    # mutant, MISSED in session 14), so the plant drops both.
    ("memo key drops the seed", MEMO, ("\"matches\": matches_key, \"seed\": int(stage.seed),",
                                       "rng = np.random.default_rng(pair_seed(stage.seed, ref.name, query.name))"),
     ("\"matches\": matches_key,", "rng = np.random.default_rng(pair_seed(0, ref.name, query.name))"), MEMOT),
    ("memo key drops lift config", MEMO, "\"pnp\": repr(stage.pnp_config), \"lift\": repr(stage.lift_config),", "\"pnp\": repr(stage.pnp_config),", MEMOT),
    ("model digest drops textures", MEMO, "    feed_digest(h, \"textures\", getattr(model, \"textures\", None))\n    return h.hexdigest()", "    return h.hexdigest()", MEMOT),
    ("bake key drops the poses", MEMO, "    feed_digest(h, \"T_ref_nerfel\", T_ref_nerfel)\n", "", MEMOT),
    # MISSED by the memo and cache files alone (sessions 7 and 13); the key's own test catches it.
    ("inversion key drops K_crop", "nerfels/solve/inversion.py", "\"rays_d\", \"center_cam\", \"K_crop\")", "\"rays_d\", \"center_cam\")", MEMOT + ICT + ["tests/solve/test_inversion_key.py"]),
    ("inversion key drops up", "nerfels/solve/inversion.py", "    feed_digest(h, \"up_cam\", None if up_cam is None", "    0 and feed_digest(h, \"up_cam\", None if up_cam is None", MEMOT + ICT),
    ("inversion cache key not checked", IC, "meta.get(\"version\") != MEMO_VERSION or meta.get(\"key\") != key", "meta.get(\"version\") != MEMO_VERSION", ICT),
    # ---- geometry/numpy_ops.py
    ("nearest_rigid transposed", NP, "out[:3, :3] = U @ Vt", "out[:3, :3] = (U @ Vt).T", NPT + STARTT),
    ("nearest_rigid bit-for-bit tol", NP, "if is_rigid(T, tol=1e-12)[0]", "if is_rigid(T, tol=tol)[0]", NPT + STARTT),
    # ---- GroundTruthStart
    ("gt start inverted", PNP, "T_gt = start_on_se3(relative_pose(ref.T_world_cam, query.T_world_cam),", "T_gt = start_on_se3(relative_pose(query.T_world_cam, ref.T_world_cam),", STARTT),
    # ---- eval aggregation
    ("cutoff mean over all finite", MET, "\"mean_r_err_deg\": float(r_errs[keep].mean())", "\"mean_r_err_deg\": float(r_errs[np.isfinite(r_errs)].mean())", METT),
    ("median over solved only", MET, "return _finite_or_none(float(np.median(errors)))", "return _finite_or_none(float(np.median(errors[np.isfinite(errors)])))", METT),
    ("errors_of scene filter", REP, "and (scene is None or p.get(\"scene\") == scene)]", "]", REPT),
    ("pair deltas against the wrong run", REP, "d = None if e is None or base is None else (e[0] - base[0], e[1] - base[1])", "d = None if e is None or base is None else (base[0] - e[0], base[1] - e[1])", REPT),
    ("bench median counts failures", "nerfels/bench.py", "    values = [v for v in values if v is not None]\n    return float(np.median(values)) if values else None", "    values = [np.inf if v is None else v for v in values]\n    return float(np.median(values)) if values else None", ["tests/test_bench_pair.py"]),
    # ---- pairs generation
    ("pairs overlap edge", PAIRS, "if min_overlap <= value <= max_overlap:", "if min_overlap < value <= max_overlap:", PAIRST),
    ("pairs image edge", PAIRS, "(u >= -0.5) & (u < b.width - 0.5) & (v >= -0.5) & (v < b.height - 0.5)", "(u >= -0.5) & (u < b.width - 0.5) & (v >= -0.5) & (v < b.height + 0.5)", PAIRST),
    ("pairs seed not honoured", PAIRS, "keep = np.random.default_rng(seed).choice", "keep = np.random.default_rng(0).choice", PAIRST),
    ("pairs relative motion inverted", PAIRS, "T = relative_pose(T_world_ref, T_world_query)\n    return float(rotation_angle_deg", "T = relative_pose(T_world_query, T_world_ref)\n    return float(rotation_angle_deg", PAIRST),
    ("pairs depth tolerance", PAIRS, "np.maximum(config.abs_tol, config.rel_tol * d)", "np.maximum(config.abs_tol, config.rel_tol)", PAIRST),
    # ---- progress, api, diagnose, stages
    ("progress tenth off by one", PROG, "return (int(n / self.total / STEP + 1e-9) + 1) * STEP * self.total", "return (int(n / self.total / STEP + 1e-9) + 2) * STEP * self.total", PROGT),
    ("progress initial ignored", PROG, "        self.n = initial\n", "        self.n = 0\n", PROGT),
    ("api keypoint noise dropped", API, "return MethodContext(features=features, keypoint_noise_px=float(keypoint_noise_px),", "return MethodContext(features=features, keypoint_noise_px=0.0,", APIT),
    ("api seed dropped", API, "model_path=None if model is None else model_file(model), seed=int(seed),", "model_path=None if model is None else model_file(model), seed=0,", APIT),
    ("diagnose ratio inverted", DIAG, "\"trace_r\": float(ratio(np.trace(p.fisher[:3, :3]), np.trace(r.fisher[:3, :3])))", "\"trace_r\": float(ratio(np.trace(r.fisher[:3, :3]), np.trace(p.fisher[:3, :3])))", DIAGT),
    ("diagnose trace_t block", DIAG, "\"trace_t\": float(ratio(np.trace(p.fisher[3:, 3:]), np.trace(r.fisher[3:, 3:])))", "\"trace_t\": float(ratio(np.trace(p.fisher[:3, :3]), np.trace(r.fisher[3:, 3:])))", DIAGT),
    ("capture keeps a stale result", ST, "c.st, c.query, c.patch_model, c.level_inputs, c.result = st, query, patch_model, level_inputs, None", "c.st, c.query, c.patch_model, c.level_inputs = st, query, patch_model, level_inputs", STT),
]
