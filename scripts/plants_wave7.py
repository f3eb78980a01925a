"""Session 7's planted bugs (docs/testing.md, "Session 7's plants"): realistic mistakes in
the code added since 2026-12-20 (the confidence test and its ambiguity, coverage
selection, the reverse-mode Nerfel Jacobian, the PnP memo, the option parser, diagnose),
each with the test files that should catch it.

    python scripts/plant_bug.py --batch scripts/plants_wave7.py [--only SUBSTRING]

Each entry: ``(where, file, old text, new text, test files)``.
"""

SEL = "nerfels/solve/selection.py"
SELT = ["tests/solve/test_coverage_selection.py", "tests/solve/test_selection.py"]
CONF = "nerfels/pose/confidence.py"
CONFT = ["tests/pose/test_confidence.py"]
OPT = "nerfels/methods/options.py"
OPTT = ["tests/methods/test_option_values.py", "tests/methods/test_options.py", "tests/methods/test_size_bounds.py"]
NP = "nerfels/solve/nerfel_patches.py"
NPT = ["tests/solve/test_jacobian_reverse.py"]
MEMO = "nerfels/methods/memo.py"
MEMOT = ["tests/methods/test_memo.py"]
DIAG = "nerfels/cli/diagnose.py"
DIAGT = ["tests/cli/test_diagnose.py"]

PLANTS = [
    ("coverage border is a depth edge", SEL, 'pad = np.pad(dz, 1, mode="edge")', 'pad = np.pad(dz, 1, mode="constant")',
     SELT),
    ("coverage depth range absolute", SEL,
     "(hi <= depth * (1 + config.depth_range)) & (lo >= depth * (1 - config.depth_range))",
     "(hi <= depth + config.depth_range) & (lo >= depth - config.depth_range)", SELT),
    ("coverage spacing not squared", SEL, "if d2.min() < spacing * spacing:", "if d2.min() < spacing:", SELT),
    ("coverage gradient floor not squared", SEL, "ok &= score >= config.min_gradient ** 2 * count",
     "ok &= score >= config.min_gradient * count", SELT),
    ("ambiguity soft score linear", CONF, "return float(np.clip(1.0 - (e / threshold_px) ** 2, 0.0, None).sum())",
     "return float(np.clip(1.0 - e / threshold_px, 0.0, None).sum())", CONFT),
    ("ambiguity refine drops the rotated translation", CONF, "R, t = dR @ R, dR @ t + xi[3:]",
     "R, t = dR @ R, t + xi[3:]", CONFT),
    ("ambiguity angle of R_a R_b", CONF, 'np.einsum("...ij,ij->...", R_a, R_b)', 'np.einsum("...ij,ji->...", R_a, R_b)',
     CONFT),
    ("ambiguity far test inverted at the edge", CONF, "far = rotation_angle_deg(R_all, T[:3, :3]) >= far_deg",
     "far = rotation_angle_deg(R_all, T[:3, :3]) > far_deg + 1.0", CONFT),
    ("option int silently truncated", OPT, "            if f != int(f):\n                raise ValueError(value)\n", "",
     OPTT),
    ("option bool 'off' refused", OPT, 'if low in ("0", "false", "no", "off"):', 'if low in ("0", "false", "no"):',
     OPTT),
    ("option size bound exclusive", OPT, "or value <= bound[0]:", "or value < bound[0]:", OPTT),
    ("reverse Jacobian translation sign", NP, "o = self.rays_o + torch.linalg.cross(self.rays_o, omega) - v",
     "o = self.rays_o + torch.linalg.cross(self.rays_o, omega) + v", NPT),
    ("reverse Jacobian rotation sign", NP, "d = self.rays_d + torch.linalg.cross(self.rays_d, omega)",
     "d = self.rays_d + torch.linalg.cross(omega, self.rays_d)", NPT),
    ("memo frame key ignores depth", MEMO, "{name: array_digest(_frame_value(frame, name)) for name in reads}",
     "{name: array_digest(_frame_value(frame, name)) for name in reads if name != \"depth\"}", MEMOT),
    ("pnp key ignores the reference depth", MEMO, "\"ref_depth\": array_digest(ref.depth), ", "", MEMOT),
    ("diagnose sigma ratio inverted", DIAG, '"sigma_r": ratio(p.sigma_r_deg, r.sigma_r_deg)',
     '"sigma_r": ratio(r.sigma_r_deg, p.sigma_r_deg)', DIAGT),
]
