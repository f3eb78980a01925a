"""Session 19's plants (docs/testing.md, "Session 19"), run as
``python scripts/plant_bug.py --batch scripts/plants_s19.py [--only SUBSTRING]``.

What session 18 added and no plant had tried: the kept outputs and near misses
(``nerfels.errors.keep_existing``, ``near_misses``, ``did_you_mean``, ``cli._args.add_overwrite_argument``,
``KeywordError``); the API's ``threads=1`` with ``restore_threads``; ``run_config``'s ``model_sha256`` and
``_resume_records``' checks; the frame poses (``nerfels.train.frame_poses``); the depth-spread term
(``weight_spread``, since §3.81 in ``render.volume``; ``pass_loss``) and ``validate.ray_moments`` / ``ray_set_density``; the
textures' resampling and roughness (``render.texture``, ``AutoDecoder.resample_textures``, the CLI's
``--texture-res`` / ``--texture-smooth``); ``memo.model_digest``'s ``DIGEST_OMITS_AT_DEFAULT``;
``scripts/mean_ends.py``; ``numerics.pin_cpu_numerics``' late call.  An entry is ``(where, file, old
text, new text, test files)``, the test files with a ``-kEXPR`` where a few tests cover it.
"""

ERR = "nerfels/errors.py"
ARGS = "nerfels/cli/_args.py"
API = "nerfels/api.py"
HARNESS = "nerfels/eval/harness.py"
FP = "nerfels/train/frame_poses.py"
AD = "nerfels/train/autodecoder.py"
VOL = "nerfels/render/volume.py"
VAL = "nerfels/train/validate.py"
TEX = "nerfels/render/texture.py"
TRAIN_CLI = "nerfels/cli/train.py"
MEMO = "nerfels/methods/memo.py"
MEAN = "scripts/mean_ends.py"
NUM = "nerfels/numerics.py"

ERR_T = ["tests/test_errors.py"]
KEPT_T = ["tests/test_errors.py", "tests/cli/test_outputs_kept.py"]
NEAR_T = ["tests/test_errors.py", "tests/cli/test_near_misses.py"]
API_T = ["tests/test_api_threads.py"]
ID_T = ["tests/eval/test_model_identity.py"]
FP_T = ["tests/train/test_frame_poses.py", "-knot planted_frame_errors"]
SPREAD_T = ["tests/train/test_depth_spread.py"]
TEX_T = ["tests/render/test_texture.py"]
RETEX_T = ["tests/train/test_retexture.py"]
DIGEST_T = ["tests/train/test_depth_spread.py", "tests/train/test_frame_poses.py", "-kdigest"]
MEAN_T = ["tests/test_mean_ends_script.py"]
NUM_T = ["tests/test_numerics.py"]

PLANTS = [
    # ------------------------------------------------------------------ outputs kept, near misses
    ("keep_existing: --overwrite ignored", ERR,
     "    if overwrite:\n        return\n    p = Path(path)", "    if False:\n        return\n    p = Path(path)", KEPT_T),
    ("keep_existing: an empty folder taken for an output", ERR,
     "        if not empty:\n            raise OutputExistsError", "        if True:\n            raise OutputExistsError",
     KEPT_T),
    ("keep_existing: a broken link not an output", ERR,
     "elif p.exists() or p.is_symlink():", "elif p.exists():", KEPT_T),
    ("keep_existing: inside= ignored (any file in the folder counts)", ERR,
     "    if inside is not None:\n        found", "    if False:\n        found", KEPT_T),
    ("near_misses: a looser cutoff (0.4: far names guessed)", ERR,
     "close = difflib.get_close_matches(text, pool, n=n, cutoff=0.6)",
     "close = difflib.get_close_matches(text, pool, n=n, cutoff=0.4)", NEAR_T),
    ("near_misses: the case-insensitive match not put first", ERR,
     "same_case = [x for x in pool if x.lower() == text.lower() and x != text]", "same_case = []", NEAR_T),
    ("near_misses: no lowercase fallback", ERR,
     "    if not close:  # a long option name", "    if False:  # a long option name", NEAR_T),
    ("near_misses: the case-insensitive match after difflib's", ERR,
     "return list(dict.fromkeys(same_case + close))[:n]", "return list(dict.fromkeys(close + same_case))[:n]",
     NEAR_T),
    ("did_you_mean: one name at most", ERR,
     "def did_you_mean(word: object, names: Iterable[object], n: int = 3) -> str:",
     "def did_you_mean(word: object, names: Iterable[object], n: int = 1) -> str:", NEAR_T),
    ("add_overwrite_argument: the older alias (--force) dropped", ARGS,
     'parser.add_argument("--overwrite", *aliases, action="store_true"',
     'parser.add_argument("--overwrite", action="store_true"', ["tests/cli/test_outputs_kept.py",
                                                               "-ksynth_keeps"]),
    ("api keywords: the near miss not named", API,
     "f\"{did_you_mean(unknown[0], names)}\")", "f\"{did_you_mean(unknown[0], ())}\")", ["tests/cli/test_near_misses.py"]),
    # ------------------------------------------------------------------ the API's threads
    ("api solve_pair: the process's thread count not put back", API,
     "        return prepare_pair(pair, spec).estimate(observers=observers)\n    finally:\n        restore_threads(before)",
     "        return prepare_pair(pair, spec).estimate(observers=observers)\n    finally:\n        pass", API_T),
    ("api evaluate: the workers' threads not the call's", API,
     "threads_per_worker=threads)", "threads_per_worker=1)", API_T + ["tests/test_api.py"]),
    ("api basin: the process's thread count not put back", API,
     "                          threads=threads, on_run=report)\n    finally:\n        restore_threads(before)",
     "                          threads=threads, on_run=report)\n    finally:\n        pass", API_T + ["tests/test_api.py"]),
    # ------------------------------------------------------------------ model_sha256, resume checks
    ("run_config: the model's sha256 not stored", HARNESS,
     '**({} if model_sha is None else {"model_sha256": model_sha}),', "**({}),", ID_T),
    ("model_sha256: the first MiB hashed only", HARNESS,
     'for block in iter(lambda: fh.read(1 << 20), b""):', "for block in [fh.read(1 << 20)]:", ID_T),
    ("_resume_records: another model file under the same path resumed", HARNESS,
     "            and stored[\"model_sha256\"] != now[\"model_sha256\"]:",
     "            and False:", ID_T),
    ("_resume_records: the same model from another checkout refused", HARNESS,
     '        ignore.add("model_path")  # the same bytes', '        pass  # the same bytes', ID_T),
    # ------------------------------------------------------------------ frame poses
    ("frame poses: the correction's translation not rotated into the Nerfel frame", FP,
     "o = (R_nc @ E[..., :3, 3:])[..., 0] + t_nc", "o = E[..., :3, 3] + t_nc", FP_T),
    ("frame poses: the correction's rotation inverted", FP,
     "d = (R_nc @ (E[..., :3, :3] @ d_cam[..., None]))[..., 0]",
     "d = (R_nc @ (E[..., :3, :3].transpose(-1, -2) @ d_cam[..., None]))[..., 0]", FP_T),
    ("frame poses: correct_poses on the Nerfel side (Exp T, not T Exp)", FP,
     "return np.asarray(T_nerfel_cam, np.float64) @ E", "return E @ np.asarray(T_nerfel_cam, np.float64)", FP_T),
    ("frame poses: the camera-frame directions not renormalised to z = 1", FP,
     "        d_cam = d_cam / d_cam[:, 2:3]  # exactly z = 1 again", "        d_cam = d_cam  # exactly z = 1 again",
     FP_T),
    ("frame poses: the gauge's mean over every frame, not the observed ones", FP,
     "self.twist[self.observed] -= self.twist[self.observed].mean(0)",
     "self.twist[self.observed] -= self.twist.mean(0)", FP_T),
    ("frame poses: unobserved frames not held at 0", FP,
     "        self.twist[~self.observed] = 0.0\n", "", FP_T),
    ("frame poses: the warm-up one step late", FP,
     "min(1.0, (self.steps + 1) / self.warmup)", "min(1.0, max(self.steps, 1) / self.warmup)", FP_T),
    ("frame poses: the decay's progress not clamped to [0, 1]", FP,
     "final_factor ** min(max(float(progress), 0.0), 1.0)", "final_factor ** float(progress)", FP_T),
    ("frame poses: the prior summed over frames, not averaged", FP,
     "self.prior * (self.twist[self.observed] ** 2).sum(-1).mean()",
     "self.prior * (self.twist[self.observed] ** 2).sum()", FP_T),
    ("frame poses: the prior's mean over every frame, unobserved too", FP,
     "self.prior * (self.twist[self.observed] ** 2).sum(-1).mean()", "self.prior * (self.twist ** 2).sum(-1).mean()",
     FP_T),
    ("frame poses: sizes' translation the length of v, not of Exp's t", FP,
     "return rot, 100.0 * np.linalg.norm(E[:, :3, 3], axis=-1)",
     "return rot, 100.0 * np.linalg.norm(xi[:, 3:].numpy(), axis=-1)", FP_T),
    ("frame poses: the report's statistics over unobserved frames too", FP,
     "        x = x[obs]\n", "        x = x\n", FP_T),
    ("frame poses: a resume's step count restarted (the warm-up again)", FP,
     'self.steps = int(state.get("steps", 0))', "self.steps = 0", FP_T),
    # ------------------------------------------------------------------ depth spread, density
    # weight_spread lives in nerfels.render.volume since §3.81 (the inversion's loss shares it)
    ("weight_spread: signed, not absolute, deviations", VOL,
     "per_pair = (out.weights * (out.t_samples - z[:, None]).abs()).sum(-1)",
     "per_pair = (out.weights * (out.t_samples - z[:, None])).sum(-1)", SPREAD_T),
    ("pass_loss: the spread averaged over every ray, not the inside ones", AD,
     "spread = (weight_spread(out, batch.depth) * inside).sum() / n_in",
     "spread = (weight_spread(out, batch.depth) * inside).mean()", SPREAD_T),
    ("pass_loss: the spread paid by free rays too", AD,
     "spread = (weight_spread(out, batch.depth) * inside).sum() / n_in",
     "spread = weight_spread(out, batch.depth).sum() / n_in", SPREAD_T),
    ("density: every inside ray taken as opaque", VAL,
     "opaque = inside & (a > render_config.mask_alpha_threshold)", "opaque = inside", SPREAD_T),
    ("density: the mean absolute deviation not normalised by the ray's alpha", VAL,
     'w1 = cat["abs_dev"][opaque] / ao', 'w1 = cat["abs_dev"][opaque]', SPREAD_T),
    ("density: the variance without the alpha normalisation of E t^2", VAL,
     'var = (cat["t2"][opaque] / ao - mean_t ** 2).clamp_min(0.0)', 'var = (cat["t2"][opaque] - mean_t ** 2).clamp_min(0.0)',
     SPREAD_T),
    ("density: the weight within strictly inside the band", VAL,
     "z.to(device).double()[out.ray_index][:, None]).abs()\n                                            <= within_m)",
     "z.to(device).double()[out.ray_index][:, None]).abs()\n                                            < within_m)",
     SPREAD_T),
    ("density: the decoder left in eval mode", VAL,
     "        decoder.train(was_training)", "        decoder.train(False)", SPREAD_T),
    # ------------------------------------------------------------------ textures
    ("resample_texture: rows and columns swapped (indexing xy)", TEX,
     'gy, gx = torch.meshgrid(g, g, indexing="ij")', 'gx, gy = torch.meshgrid(g, g, indexing="ij")', TEX_T),
    ("texture_roughness: the spacing 2 / R, not 2 / (R - 1)", TEX,
     "inv_h = 0.5 * (R - 1)", "inv_h = 0.5 * R", TEX_T),
    ("resample_textures: the optimiser keeps the old textures (the new ones never train)", AD,
     '            group["params"] = [new if p is old else p for p in group["params"]]', "            pass", RETEX_T),
    ("train --texture-res: the render called unchanged by the wrong divisor", TRAIN_CLI,
     "exact = (R - 1) % (old - 1) == 0", "exact = (R - 1) % old == 0", RETEX_T),
    ("train --texture-smooth: the weight ignored on a resume", TRAIN_CLI,
     "        trainer.config = trainer.config.replace(**later)",
     "        pass", RETEX_T),
    ("model_digest: a field left out whatever its value", MEMO,
     "if name in stored and stored[name] == defaults.get(name, dataclasses.MISSING):", "if name in stored:",
     DIGEST_T + ["tests/train/test_retexture.py"]),
    ("DIGEST_OMITS_AT_DEFAULT: depth_spread_weight not in it (every cache invalidated)", AD,
     '"frame_pose_prior",\n                               "depth_spread_weight")', '"frame_pose_prior")', DIGEST_T),
    # ------------------------------------------------------------------ mean_ends.py
    ("mean_ends: the chordal mean a reflection when the sum's det is negative", MEAN,
     "D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)))])", "D = np.eye(3)", MEAN_T),
    ("mean_ends: the centre from R t, not R^T t", MEAN,
     'centres = -np.einsum("kji,kj->ki", Ts[:, :3, :3], Ts[:, :3, 3])',
     'centres = -np.einsum("kij,kj->ki", Ts[:, :3, :3], Ts[:, :3, 3])', MEAN_T),
    ("mean_ends: a failed pair's pose averaged", MEAN,
     'for p in doc["pairs"] if p.get("status") == "ok"}', 'for p in doc["pairs"]}', MEAN_T),
    ("mean_ends: the truth as the inverse relative pose", MEAN,
     "return relative_pose(seq.find_frame(key[0]).T_world_cam, seq.find_frame(key[1]).T_world_cam)",
     "return relative_pose(seq.find_frame(key[1]).T_world_cam, seq.find_frame(key[0]).T_world_cam)", MEAN_T),
    ("mean_ends: the distance between runs' centres read as their rotation", MEAN,
     "[statistics.median(x[0] for x in d), statistics.median(x[1] for x in d)]",
     "[statistics.median(x[0] for x in d), statistics.median(x[0] for x in d)]", MEAN_T),
    # ------------------------------------------------------------------ numerics
    ("pin_cpu_numerics: a late call sets the variables (session 18's leak)", NUM,
     "    if effective:\n        for key, value in PINNED.items():", "    if True:\n        for key, value in PINNED.items():",
     NUM_T),
    ("pin_cpu_numerics: session 18's code back (an in-process demo's variables reach later tests' workers)", NUM,
     '    effective = not ({"torch", "numpy"} & set(sys.modules))\n    if effective:\n'
     '        for key, value in PINNED.items():\n            os.environ.setdefault(key, value)\n'
     '    return {**{k: os.environ.get(k) for k in PINNED}, "effective": effective}',
     '    wanted = dict(PINNED)\n    effective = not ({"torch", "numpy"} & set(sys.modules))\n'
     '    for key, value in wanted.items():\n        os.environ.setdefault(key, value)\n'
     '    return {**{k: os.environ[k] for k in wanted}, "effective": effective}',
     ["tests/cli/test_outputs_kept.py", "-kdemo"]),
    ("pin_cpu_numerics: numpy loaded first not counted as late", NUM,
     'effective = not ({"torch", "numpy"} & set(sys.modules))', 'effective = not ({"torch"} & set(sys.modules))', NUM_T),
    ("pin_cpu_numerics: the user's own setting overwritten", NUM,
     "            os.environ.setdefault(key, value)", "            os.environ[key] = value", NUM_T),
]
