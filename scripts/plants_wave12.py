"""Session 12's planted bugs (docs/testing.md, "Session 12"): realistic one-line mistakes
in the code sessions 11-12 added and no earlier wave covered: the paired statistics
(``eval/paired.py``), the planted real-data causes (``data/degrade.py``), the hybrid
renderer (``render/baked.py``'s ``HybridField``), the encoding window
(``render/encoding.py``), the per-frame correction solve (``eval/frame_corrections.py``),
the numpy SE(3) exp / log (``geometry/numpy_ops.py``), ``basin_centre``, the ``--start FILE``
sha256, and the secant LM stages (``JointConfig.lm_fd_step`` / ``lm_fd_schedule``,
``RefineMethod._warm_starts`` and the warm-start chain of ``refine_pnp``).  Each with the
test files that cover its code.

    python scripts/plant_bug.py --batch scripts/plants_wave12.py [--only SUBSTRING]

Each entry: ``(where, file, old text, new text, test files)``.  The "before" run of
docs/testing.md used the test files of main 73525d5; the files added by this campaign are
the last in their lists (``NEW_TESTS``; the secant stages' two new tests are in
``tests/methods/test_secant_schedule.py`` itself), so the batch as written reruns the "after" state;
a listed file that does not exist is dropped from its list (so on a tree without the new
files the batch reruns the "before" state).
"""

import os

PAIRED = "nerfels/eval/paired.py"
PAIREDT = ["tests/eval/test_paired.py", "tests/eval/test_paired_properties.py"]
DEG = "nerfels/data/degrade.py"
DEGT = ["tests/data/test_degrade.py", "tests/data/test_degrade_properties.py"]
HYB = "nerfels/render/baked.py"
HYBT = ["tests/render/test_hybrid.py"]
ENC = "nerfels/render/encoding.py"
ENCT = ["tests/render/test_encoding_window.py", "tests/render/test_encoding.py"]
FC = "nerfels/eval/frame_corrections.py"
FCT = ["tests/eval/test_frame_corrections.py", "tests/eval/test_frame_corrections_losses.py"]
NP = "nerfels/geometry/numpy_ops.py"
NPT = ["tests/eval/test_gt_check.py", "tests/data/test_degrade.py"]
BASIN = "nerfels/eval/basin.py"
BASINT = ["tests/eval/test_basin.py", "tests/eval/test_basin_centre.py"]
PNP = "nerfels/methods/pnp.py"
HARN = "nerfels/eval/harness.py"
STARTT = ["tests/cli/test_start_file.py", "tests/methods/test_start_sha256.py"]
REF = "nerfels/methods/refine.py"
JOINT = "nerfels/solve/joint.py"
SECT = ["tests/methods/test_secant_schedule.py"]

NEW_TESTS = ["tests/eval/test_paired_properties.py", "tests/data/test_degrade_properties.py",
             "tests/eval/test_frame_corrections_losses.py", "tests/eval/test_basin_centre.py",
             "tests/methods/test_start_sha256.py"]


def _existing(tests: list[str]) -> list[str]:
    return [t for t in tests if os.path.exists(t)]


PLANTS = [
    # ------------------------------------------------------------------ paired statistics
    ("paired: Clopper-Pearson lower bound's second shape n - k", PAIRED,
     "lo = 0.0 if k == 0 else float(betaincinv(k, n - k + 1, a))",
     "lo = 0.0 if k == 0 else float(betaincinv(k, n - k, a))", PAIREDT),
    ("paired: Wilcoxon tie correction over 24", PAIRED,
     "float((tie_counts ** 3 - tie_counts).sum()) / 48.0", "float((tie_counts ** 3 - tie_counts).sum()) / 24.0",
     PAIREDT),
    # (first run on main 73525d5's ``hi = s[max(0, int(math.ceil((1.0 - a) * b)) - 1)]`` ->
    # ``hi = s[min(b - 1, int(math.ceil((1.0 - a) * b)))]``; the interval is now written with
    # one cut count ``k`` for both ends, and the plant with it)
    ("paired: percentile interval's upper order statistic one too high", PAIRED,
     "return float(s[k]), float(s[b - 1 - k])", "return float(s[k]), float(s[min(b - 1, b - k)])", PAIREDT),
    # the bug found by this campaign, planted back: a B floored without the rounding allowance
    # (at 90% and 2000 draws it cut 99 draws below the interval and 100 above)
    ("paired: the cut count floored without the rounding allowance", PAIRED,
     "math.floor((1.0 - confidence) / 2.0 * b + 1e-9)", "math.floor((1.0 - confidence) / 2.0 * b)", PAIREDT),
    ("paired: the bootstrap resamples the other run on its own (unpaired)", PAIRED,
     "mo = np.median(o[idx], axis=1)", "mo = np.median(o[rng.integers(0, b.size, size=(draws, b.size))], axis=1)",
     PAIREDT),
    ("paired: Holm not made monotone", PAIRED,
     "running = max(running, min(1.0, (m - k) * float(p[i])))", "running = min(1.0, (m - k) * float(p[i]))",
     PAIREDT),
    # ------------------------------------------------------------------ degrade
    ("degrade: depth noise sigma linear in z", DEG,
     "sigma = config.depth_noise_a + config.depth_noise_b * d**2",
     "sigma = config.depth_noise_a + config.depth_noise_b * d", DEGT),
    ("degrade: depth quantised by floor, not to the nearest step", DEG,
     "np.round(d / config.depth_quant_m) * config.depth_quant_m", "np.floor(d / config.depth_quant_m) * config.depth_quant_m",
     DEGT),
    ("degrade: a depth step relative to the farther depth", DEG,
     "(np.abs(a - b) > rel * np.minimum(a, b))", "(np.abs(a - b) > rel * np.maximum(a, b))", DEGT),
    ("degrade: edge window edge_px + 1 wide, not 2 edge_px + 1", DEG,
     "k = 2 * config.edge_px + 1", "k = config.edge_px + 1", DEGT),
    ("degrade: sub-frame poses past the last frame do not wrap to frame 0", DEG,
     "T1 = poses[(i + 1) % N]", "T1 = poses[min(i + 1, N - 1)]", DEGT),
    ("degrade: rolling-shutter row time over the width", DEG,
     "row_t = index + rs_tau * (v - v0) / height", "row_t = index + rs_tau * (v - v0) / width", DEGT),
    # ------------------------------------------------------------------ hybrid, encoding window
    ("hybrid: every Nerfel shaded along the first Nerfel's fixed direction", HYB,
     "self.view_dirs[idx].to(x.dtype)  # [P, 1, 3]", "self.view_dirs[:1].to(x.dtype)  # [P, 1, 3]", HYBT),
    ("encoding window: band weights per component, not per band (repeat for repeat_interleave)", ENC,
     "w = w.repeat_interleave(p.shape[-1])", "w = w.repeat(p.shape[-1])", ENCT),
    ("encoding window: band k raised over [k + 1, k + 2]", ENC,
     "(float(alpha) - k).clamp(0, 1)", "(float(alpha) - k - 1).clamp(0, 1)", ENCT),
    # ------------------------------------------------------------------ frame corrections
    ("frame corrections: Cauchy cost without its half", FC,
     "return 0.5 * np.log1p(z * z)", "return np.log1p(z * z)", FCT),
    ("frame corrections: Cauchy IRLS weight squared", FC,
     "return 1.0 / (1.0 + z * z)", "return 1.0 / (1.0 + z * z) ** 2", FCT),
    ("frame corrections: gradient without the IRLS weight", FC,
     "g[idx] += J.T @ (w * z)", "g[idx] += J.T @ z", FCT),
    ("frame corrections: prior_sigma's rotation left in degrees", FC,
     "[math.radians(sigma_r_deg)] * 3", "[sigma_r_deg] * 3", FCT),
    # ------------------------------------------------------------------ numpy SE(3)
    ("numpy se3_exp: V's second coefficient over th^2", NP,
     "(th - math.sin(th)) / th ** 3 * W @ W", "(th - math.sin(th)) / th ** 2 * W @ W", NPT),
    ("numpy hat_np transposed (exp and log stay each other's inverse)", NP,
     "return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])",
     "return np.array([[0.0, v[2], -v[1]], [-v[2], 0.0, v[0]], [v[1], -v[0], 0.0]])", NPT),
    # ------------------------------------------------------------------ basin centre, --start sha256
    ("basin_centre: a NaN centre accepted", BASIN,
     "if T.shape != (4, 4) or not np.all(np.isfinite(T)):", "if T.shape != (4, 4):", BASINT),
    ("start sha256 of the first MiB only", PNP,
     "            for block in iter(lambda: fh.read(1 << 20), b\"\"):\n                h.update(block)",
     "            h.update(fh.read(1 << 20))", STARTT),
    ("start sha256 check inverted on the start's name", HARN,
     "if \"start_sha256\" in stored and stored.get(\"start\") == now.get(\"start\") \\",
     "if \"start_sha256\" in stored and stored.get(\"start\") != now.get(\"start\") \\", STARTT),
    # ------------------------------------------------------------------ secant LM stages
    ("secant: lm_fd_step not passed to the patch Jacobian", JOINT,
     "patch_jacobian(self.patch_model, T.detach(), cfg.lm_fd_step,\n",
     "patch_jacobian(self.patch_model, T.detach(),\n", SECT),
    # (first run on 73525d5's ``lm_jacobian="central-differences"``; main 89ee67e's stages take
    # ``lm_jacobian="secant"``, and the plant with it)
    ("secant: a schedule stage keeps the config's own Jacobian", REF,
     "lm_jacobian=\"secant\", lm_fd_step=float(h),", "lm_fd_step=float(h),", SECT),
    ("secant: stages run fine to coarse", REF,
     "for h in self.joint.lm_fd_schedule if secant else ()", "for h in sorted(self.joint.lm_fd_schedule) if secant else ()",
     SECT),
    ("warm starts: every stage started at PnP, not where the last ended", REF,
     "r = stage_k.refine(st_k, query, m, observers)", "r = stage_k.refine(st, query, m, observers)", SECT),
]
# A second round (docs/testing.md, "Session 12": run after the tests above were added, so its
# "before" is this campaign's tests): five more slips in the same code.
PLANTS += [
    ("round 2 paired: rescore swaps the two errors", PAIRED,
     'new["t_err_m"], new["r_err_deg"] = pose_errors_np(', 'new["r_err_deg"], new["t_err_m"] = pose_errors_np(',
     PAIREDT),
    ("round 2 paired: a reference pair without a status read as failed", PAIRED,
     'status = rec.get("status", "ok")', 'status = rec.get("status", "failed")', PAIREDT),
    ("round 2 paired: a NaN error let through as an error", PAIRED,
     "if not (v >= 0.0):  # NaN or negative", "if v < 0.0:  # NaN or negative", PAIREDT),
    ("round 2 degrade: a step between rows marks the lower row only", DEG,
     "            step[1:] |= j\n            step[:-1] |= j\n        else:",
     "            step[1:] |= j\n        else:", DEGT),
    ("round 2 degrade: exposure bias added after the clip", DEG,
     "np.round(np.clip(c * gains + bias, 0.0, 1.0) * 255.0)", "np.round((np.clip(c * gains, 0.0, 1.0) + bias) * 255.0)",
     DEGT),
]

# A third round: the paired table's cells (``format_paired``) and negative rolling-shutter times.
PLANTS += [
    ("round 3 paired table: a line at the interval's lower end reads below", PAIRED,
     'return "below" if line < ci[0] else', 'return "below" if line <= ci[0] else', PAIREDT),
    ("round 3 paired table: below and above swapped", PAIRED,
     'return "below" if line < ci[0] else ("above" if line > ci[1] else "inside")',
     'return "above" if line < ci[0] else ("below" if line > ci[1] else "inside")', PAIREDT),
    ("round 3 paired table: translation in metres under a cm heading", PAIRED,
     '("t", "t (cm)", 100.0, 2)', '("t", "t (cm)", 1.0, 2)', PAIREDT),
    ("round 3 degrade: a negative readout does not re-render", DEG,
     "return self.blur_exposure > 0 or self.rs_tau != 0", "return self.blur_exposure > 0 or self.rs_tau > 0", DEGT),
]

PLANTS = [(where, path, old, new, _existing(tests)) for where, path, old, new, tests in PLANTS]
