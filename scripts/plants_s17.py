"""Session 17's plants (docs/testing.md, "Session 17"), run as
``python scripts/plant_bug.py --batch scripts/plants_s17.py [--only SUBSTRING]``.

What session 16 added and no plant had tried: the objective at any pose
(``solve.information.pose_cost`` / ``pose_costs`` / ``student_nll``, ``JointOptimizer.terms_at``);
a solve's objective rebuilt from its start (``eval.pose_costs``, ``scripts/cost_at_poses.py``); the
Nerfel / oracle hybrids (``ReferenceColourField``, ``depth_patches``, ``geometry=`` /
``appearance=``); the blurred-level refusal; the tests' own holds (``HOLD_ENV``, ``held_solves``,
``paced_solves``); and this session's fix of the viewer's abort at exit.  An entry is ``(where,
file, old text, new text, test files)``, the test files with a ``-kEXPR`` where a few tests cover it.
"""

INFO = "nerfels/solve/information.py"
JOINT = "nerfels/solve/joint.py"
COSTS = "nerfels/eval/pose_costs.py"
SCRIPT = "scripts/cost_at_poses.py"
NP = "nerfels/solve/nerfel_patches.py"
METHOD = "nerfels/methods/nerfels.py"
POSE_COST = ["tests/solve/test_pose_cost.py", "tests/test_cost_at_poses.py"]
START_OBJECTIVE = [*POSE_COST, "tests/eval/test_pose_costs.py"]
HYBRID = ["tests/solve/test_nerfel_patches_hybrid.py"]
HYBRID_METHOD = ["tests/methods/test_nerfels_method.py", "-kgeometry_and_appearance"]
VIEWER_HELD = ["tests/viz/test_helpers.py", "tests/viz/test_viewer_misuse.py", "tests/viz/test_viser_app.py",
               "-kheld or two_clients or worker_solve"]
EXIT = ["tests/viz/test_viewer_exit.py", "-kmeasurement_in_progress"]

PLANTS = [
    # ------------------------------------------------------------------ the objective at any pose
    ("student_nll: the scale's log term not times the dimension", INFO,
     "return float(d * math.log(sigma) + 0.5 * (nu + d)", "return float(math.log(sigma) + 0.5 * (nu + d)", POSE_COST),
    ("student_nll: the exponent nu / 2, not (nu + d) / 2", INFO,
     "return float(d * math.log(sigma) + 0.5 * (nu + d)", "return float(d * math.log(sigma) + 0.5 * (nu)", POSE_COST),
    ("pose_cost: a splat's neighbour choice kept from the last pose", INFO,
     "    if forget is not None:\n        forget()", "    if False:\n        forget()", POSE_COST),
    ("pose_cost: the scale reported is the problem's, not the one used", INFO,
     "sigma = float(problem.sigma_photo if sigma_photo is None else sigma_photo)",
     "sigma = float(problem.sigma_photo)", POSE_COST),
    ("pose_cost: the profiled scale without the floor the solver keeps", INFO,
     "sigma_star = float(student_sigma(e, cfg.photo_student_nu, cfg.sigma_photo_min))",
     "sigma_star = float(student_sigma(e, cfg.photo_student_nu, 0.0))", POSE_COST),
    ("pose_costs: another scale's weight 1 / f, not 1 / f^2", INFO,
     "photo.weight / f**2, photo.robust, photo.scale * f,", "photo.weight / f, photo.robust, photo.scale * f,",
     POSE_COST),
    ("pose_costs: another scale leaves the kernel's scale as it was", INFO,
     "photo.weight / f**2, photo.robust, photo.scale * f,", "photo.weight / f**2, photo.robust, photo.scale,",
     POSE_COST),
    ("pose_costs: the reprojection term counted under reprojection=false", INFO,
     'total = sum(v for k, v in terms.items() if k != "reprojection" or problem.config.reprojection)',
     "total = sum(terms.values())", POSE_COST),
    ("terms_at: the scale it was given left in the problem", JOINT,
     "            self.sigma_photo, self._photo_at = held", "            self._photo_at = held[1]", POSE_COST),
    ("terms_at: a scale of 0 taken", JOINT,
     "if not (math.isfinite(sigma_photo) and sigma_photo > 0):", "if not (math.isfinite(sigma_photo) and sigma_photo >= 0):",
     POSE_COST),
    # ------------------------------------------------------------------ a solve's objective from a start
    ("StartObjective: the start not passed (every objective PnP's)", COSTS,
     "ctx = dataclasses.replace(context, start=start, options=options,", "ctx = dataclasses.replace(context, options=options,",
     START_OBJECTIVE),
    ("StartObjective.solve_from: the restart at the objective's own start, not the pose given", COSTS,
     "return joint_problem(c.st, np.asarray(T_start, np.float64),",
     "return joint_problem(c.st, np.asarray(c.st.pnp.T_query_ref, np.float64),", START_OBJECTIVE),
    ("StartObjective.solve_from: the iterations asked for ignored (the 0 of the objective's build)", COSTS,
     "joint = dataclasses.replace(c.joint, iters=int(iters), blur_sigmas=())",
     "joint = dataclasses.replace(c.joint, blur_sigmas=())", START_OBJECTIVE),
    ("costs_at: the scales paired with the wrong names", COSTS,
     "pose_costs(problem, np.asarray(T, np.float64), list(sigmas.values()))",
     "pose_costs(problem, np.asarray(T, np.float64), list(sigmas.values())[::-1])", START_OBJECTIVE),
    ("cost_at_poses: the truth as the inverse relative pose", SCRIPT,
     "T_gt = nearest_rigid(relative_pose(seq[ref].T_world_cam, seq[query].T_world_cam))",
     "T_gt = nearest_rigid(relative_pose(seq[query].T_world_cam, seq[ref].T_world_cam))", START_OBJECTIVE),
    ("cost_at_poses: each objective's own start swapped (restarts from the wrong pose skipped)", SCRIPT,
     'own_start = {"gt": "truth", "pnp": "pnp"}[a]', 'own_start = {"gt": "pnp", "pnp": "truth"}[a]', START_OBJECTIVE),
    # ------------------------------------------------------------------ the hybrids
    ("reference colour: the Nerfel's rotation transposed", NP,
     "X = (x * self.radius) @ Tk[:, :3, :3].transpose(-1, -2) + Tk[:, None, :3, 3]",
     "X = (x * self.radius) @ Tk[:, :3, :3] + Tk[:, None, :3, 3]", HYBRID),
    ("reference colour: fx for fy in the reference projection", NP,
     "uv = torch.stack([c.fx * X[..., 0] / z + c.cx, c.fy * X[..., 1] / z + c.cy], -1)",
     "uv = torch.stack([c.fx * X[..., 0] / z + c.cx, c.fx * X[..., 1] / z + c.cy], -1)", HYBRID),
    ("reference colour: the sphere's radius dropped (a wrong scale)", NP,
     "X = (x * self.radius) @ Tk[:, :3, :3].transpose(-1, -2) + Tk[:, None, :3, 3]",
     "X = x @ Tk[:, :3, :3].transpose(-1, -2) + Tk[:, None, :3, 3]", HYBRID),
    ("reference colour: every sample in the first Nerfel's frame", NP,
     "Tk = T[code[:, 0, 0].round().long()]  # [P, 4, 4]", "Tk = T[torch.zeros(len(code), dtype=torch.long)]  # [P, 4, 4]",
     HYBRID),
    ("nerfel reference colours: rendered through T_ref_nerfel, not its inverse", NP,
     "T_nr = se3_inverse(base.T_ref_nerfel).to(base.dtype)", "T_nr = base.T_ref_nerfel.to(base.dtype)", HYBRID),
    ("depth_patches: the splat's own query pixels kept, not the Nerfels'", "nerfels/solve/splat.py",
     "sp.uv, sp.inside = base.uv.clone(), base.inside.clone()", "pass", HYBRID),
    ("nerfels method: appearance=reference coloured by the query frame", METHOD,
     "return ReferenceColourPatches(patches, image_tensor(ref.rgb), chosen.camera_ref)",
     "return ReferenceColourPatches(patches, image_tensor(query.rgb), chosen.camera_ref)", HYBRID_METHOD),
    ("nerfels method: geometry=depth silently ignored with appearance=field", METHOD,
     'if patches is None or (geometry, appearance) == ("field", "field"):',
     'if patches is None or appearance == "field":', HYBRID_METHOD),
    ("nerfels method: geometry=depth's appearance ignored (always the reference)", METHOD,
     "return depth_patches(patches, image_tensor(ref.rgb), ref.depth, chosen.camera_ref, appearance)",
     'return depth_patches(patches, image_tensor(ref.rgb), ref.depth, chosen.camera_ref, "reference")',
     HYBRID_METHOD),
    # ------------------------------------------------------------------ the blurred-level refusal
    ("blur refusal: only when every level is blurred", "nerfels/methods/refine.py",
     "if not source.blurred_levels and any(b > 0 for b in joint.blur_sigmas):",
     "if not source.blurred_levels and all(b > 0 for b in joint.blur_sigmas):", ["tests/methods/test_blur_levels_refused.py"]),
    ("blur refusal: sharp levels refused too", "nerfels/methods/refine.py",
     "if not source.blurred_levels and any(b > 0 for b in joint.blur_sigmas):",
     "if not source.blurred_levels and any(b >= 0 for b in joint.blur_sigmas):", ["tests/methods/test_blur_levels_refused.py"]),
    # ------------------------------------------------------------------ the tests' own holds
    ("HOLD_ENV: the hold one pair late (N + 1 saved)", "tests/eval/test_harness.py",
     "    if saved < int(n):\n        return", "    if saved <= int(n):\n        return",
     ["tests/cli/test_signals.py", "tests/eval/test_harness.py", "-kgroup or hold_begins"]),
    ("held_solves: the solve not held at all", "tests/viz/helpers.py",
     "with gated_solves(lambda _rec, _event: release.wait(timeout)):",
     "with gated_solves(lambda _rec, _event: None):", VIEWER_HELD),
    ("paced_solves: no pause per step", "tests/viz/helpers.py",
     "        if isinstance(event, StepState):\n            time.sleep(step_s)",
     "        if isinstance(event, StepState):\n            pass", ["tests/viz/test_helpers.py", "tests/viz/test_viewer_load.py"]),
    # ------------------------------------------------------------------ this session's fix of the abort at exit
    ("viewer close: the old bounded waits (5 s a solve, 2 s a thread) for the app's threads",
     "nerfels_viz/viser_app/controller.py", "CLOSE_WAIT_S = 120.0", "CLOSE_WAIT_S = 2.0", EXIT),
    ("Pull tab: a measurement in progress not stopped at the close", "nerfels_viz/viser_app/panels/information.py",
     "            problem = _UntilClosed(problem, self._closed)", "            pass", EXIT),
]
