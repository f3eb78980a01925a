"""Session 20's plants (docs/testing.md, "Session 20: plants, RNGs, writers"), run as
``python scripts/plant_bug.py --batch scripts/plants_s20.py [--only SUBSTRING]``.

What session 19 added or changed and no plant had tried: §3.81's spread term in the inversion
(``InversionConfig.depth_spread_weight``, ``NerfelInversion.terms_of`` / ``spread_of``, the batch's
spreads, the memo key's ``_LATER_FIELDS``) and the ``nerfels`` method's ``inversion_*`` options
(``methods.nerfels.inversion_config``), ``render.volume.weight_spread``; ``scripts/mean_ends.py``'s
``--vs`` (``compare_groups``, ``error_vectors``, ``cosine``); ``nerfels.cli._signals`` (the watched
Ctrl-C, ``interrupted``, ``note_written``, ``kept_records``) and ``main``'s exit codes and
``kept_text``; ``demo.json``'s relative paths (``cli_demo.demo_paths`` / ``read_demo`` /
``previous_demo``) and ``nerfels view DIR`` (``cli_view.demo_arguments``); the library writers'
``overwrite=`` (``Recorder.save``, ``RerunSink``, ``compare_runs``, ``demo_scene``); the train
reports' counts (``ReportBudget``, ``first_rows``, ``held_out_pairs(take=)``, ``scored_counts``);
``config_informational`` (``harness._resume_records``); ``cli.train._resumable_overrides``;
``RerunSink``'s constructor clean-up; ``train_many.kept``; ``tests/conftest.py``'s process-state
check.  An entry is ``(where, file, old text, new text, test files)``, the test files with a
``-kEXPR`` where a few tests cover it.
"""

INV = "nerfels/solve/inversion.py"
NM = "nerfels/methods/nerfels.py"
VOL = "nerfels/render/volume.py"
MEAN = "scripts/mean_ends.py"
SIG = "nerfels/cli/_signals.py"
CLI = "nerfels/cli/__init__.py"
DEMO = "nerfels_viz/cli_demo.py"
VIEW = "nerfels_viz/cli_view.py"
EVENTS = "nerfels/solve/events.py"
SINK = "nerfels_viz/rerun_sink.py"
REPORT = "nerfels/eval/report.py"
DEMO_DATA = "nerfels/data/demo.py"
TRAINING = "nerfels/cli/_training.py"
VAL = "nerfels/train/validate.py"
CROSS = "nerfels/eval/crossview.py"
HARNESS = "nerfels/eval/harness.py"
TRAIN_CLI = "nerfels/cli/train.py"
MANY = "nerfels/cli/train_many.py"
CONFTEST = "tests/conftest.py"
HELPERS = "tests/helpers.py"

SPREAD_T = ["tests/solve/test_inversion_spread.py", "-knot heavier"]
OPTS_T = ["tests/solve/test_inversion_spread.py", "-koptions or refused"]
VOL_T = ["tests/train/test_depth_spread.py", "tests/solve/test_inversion_spread.py", "-knot heavier"]
MEAN_T = ["tests/test_mean_ends_script.py"]
SIG_T = ["tests/cli/test_signals.py", "tests/cli/test_interrupts.py",
         "-kkept_text or handler or first_signal or main_reports or ctrl_c or catches_the_interrupt"]
KEPT_T = ["tests/cli/test_interrupts.py", "-kkept_text or kept_records"]
DEMO_T = ["tests/viz/test_demo.py", "-kmoved or demo_paths or demo_arguments"]
LIB_T = ["tests/test_library_outputs.py"]
REP_T = ["tests/train/test_report_counts.py"]
CFG_T = ["tests/eval/test_config_keys.py"]
OVER_T = ["tests/train/test_retexture.py", "tests/train/test_depth_spread.py", "tests/train/test_frame_poses.py",
          "tests/train/test_cli_refusals.py", "-kcli or refus or resume"]
SINKC_T = ["tests/viz/test_rerun_sink_window.py", "tests/viz/test_rerun_sink.py", "tests/test_library_outputs.py",
           "-kconstructor or keeps or failed or before_enter or never_closed"]
PS_T = ["tests/test_process_state.py"]
MANY_T = ["tests/cli/test_train_many_signals.py"]

PLANTS = [
    # ------------------------------------------------------------------ the inversion's spread term
    ("inversion terms_of: the spread averaged over every ray, free ones too", INV,
     "spread_mean = (spread * inside).sum(-1) / n_in", "spread_mean = spread.sum(-1) / n_in", SPREAD_T),
    ("inversion terms_of: the spread added unweighted", INV,
     "total = total + c.depth_spread_weight * spread_mean", "total = total + spread_mean", SPREAD_T),
    ("inversion spread_of: computed at weight 0 (the losses gain a key, the cost a render pass)", INV,
     "        if self.config.depth_spread_weight <= 0:\n            return None",
     "        if self.config.depth_spread_weight < 0:\n            return None", SPREAD_T),
    ("inversion spread_of: the spread about the rendered depth, not the crop's", INV,
     "return weight_spread(out, self.depth_all[pix].expand(A, pix.numel()))",
     "return weight_spread(out, out.t.reshape(A, pix.numel()).detach())", SPREAD_T),
    ("inversion batch: every Nerfel's spread about the first Nerfel's depth", INV,
     "z = torch.cat([inv.depth_all[pix].expand(b[0].shape[0], pix.numel()).reshape(-1)",
     "z = torch.cat([self.invs[0].depth_all[pix].expand(b[0].shape[0], pix.numel()).reshape(-1)", SPREAD_T),
    ("inversion events: the spread of hypothesis 0, not of the best one", INV,
     'losses["spread"] = float(terms.spread[j])', 'losses["spread"] = float(terms.spread[0])', SPREAD_T),
    ("inversion memo key: depth_spread_weight not a later field (every stored inversion missed)", INV,
     '"code_init": "random", "depth_spread_weight": 0.0}', '"code_init": "random"}', SPREAD_T),
    ("InversionConfig: a negative spread weight accepted", INV,
     '("depth_spread_weight", self.depth_spread_weight >= 0, ">= 0"),',
     '("depth_spread_weight", True, ">= 0"),', SPREAD_T),
    ("nerfels options: a float option of 0 read as the preset's", NM,
     "if (v := float(options[k])) >= 0}", "if (v := float(options[k])) > 0}", OPTS_T),
    ("nerfels options: inversion_depth_spread sets the depth weight", NM,
     '"inversion_depth_spread": "depth_spread_weight",', '"inversion_depth_spread": "depth_weight",', OPTS_T),
    ("nerfels options: inversion_code_init ignored", NM,
     '    if str(options["inversion_code_init"]):', '    if False:', OPTS_T),
    ("nerfels options: inversion_depth_weight's default 0 (the depth presets' 0.5 dropped)", NM,
     '"inversion_depth_weight": -1.0,', '"inversion_depth_weight": 0.0,', OPTS_T),
    ("weight_spread: the depth looked up by the Nerfel's index, not the ray's", VOL,
     "    z = depth.reshape(-1)[out.ray_index]  # [P]", "    z = depth.reshape(-1)[out.nerfel_index]  # [P]", VOL_T),
    ("weight_spread: the mean over the samples, not the sum", VOL,
     "per_pair = (out.weights * (out.t_samples - z[:, None]).abs()).sum(-1)",
     "per_pair = (out.weights * (out.t_samples - z[:, None]).abs()).mean(-1)", VOL_T),
    # ------------------------------------------------------------------ mean_ends.py --vs
    ("mean_ends --vs: the pairs of group A and of B's first run only, not of every run of both", MEAN,
     "keys = sorted(set.intersection(*(set(s) for s in solved_a + solved_b)))",
     "keys = sorted(set.intersection(*(set(s) for s in solved_a)) & set(solved_b[0]))", MEAN_T),
    ("mean_ends error_vectors: the rotation error in the right chart (R_G^T R_T)", MEAN,
     "r = np.degrees(Rotation.from_matrix(T[:3, :3] @ G[:3, :3].T).as_rotvec())",
     "r = np.degrees(Rotation.from_matrix(G[:3, :3].T @ T[:3, :3]).as_rotvec())", MEAN_T),
    ("mean_ends error_vectors: the truth's centre with the wrong sign", MEAN,
     "c = -T[:3, :3].T @ T[:3, 3] + G[:3, :3].T @ G[:3, 3]", "c = -T[:3, :3].T @ T[:3, 3] - G[:3, :3].T @ G[:3, 3]",
     MEAN_T),
    ("mean_ends cosine: a zero error vector read as the same direction", MEAN,
     "return float(np.dot(a, b) / n) if n > 0 else 0.0", "return float(np.dot(a, b) / n) if n > 0 else 1.0", MEAN_T),
    ("mean_ends --vs: the centre's same-way count read from the rotation's cosines", MEAN,
     '"cos_c_positive": sum(r["cos_c"] > 0 for r in rows)', '"cos_c_positive": sum(r["cos_r"] > 0 for r in rows)',
     MEAN_T),
    ("mean_ends main: --vs's groups swapped (A printed as B)", MEAN,
     "vs = compare_groups(args.dataset, args.runs, args.vs)", "vs = compare_groups(args.dataset, args.vs, args.runs)",
     MEAN_T),
    # ------------------------------------------------------------------ signals and exit codes
    ("signals: a second Ctrl-C no longer breaks a slow cleanup", SIG,
     "if raising[0] and (len(received) == 1 or signum == signal.SIGINT):", "if raising[0] and len(received) == 1:",
     SIG_T),
    ("signals: ctrl_c=True not watched (a caught Ctrl-C exits 0)", SIG,
     "for signum in (*signals, signal.SIGINT) if ctrl_c and signal.SIGINT not in signals else signals:",
     "for signum in signals:", SIG_T),
    ("signals: interrupted() says plain 'interrupted' for SIGTERM too", SIG,
     'return "interrupted" if signum == signal.SIGINT else', 'return "interrupted" if signum in (2, 15) else', SIG_T),
    ("main: a caught interrupt's status from the last signal, not the first", CLI,
     "        return 128 + received[0]\n    return status", "        return 128 + received[-1]\n    return status",
     SIG_T),
    ("kept_text: only the last file written named", CLI,
     'written = [str(p) for p in getattr(args, "_written", None) or ()]',
     'written = [str(p) for p in getattr(args, "_written", None) or ()][-1:]', KEPT_T),
    ("kept_text: a command's empty account printed as it is", CLI,
     "        if text:\n            return text", "        if text is not None:\n            return text", KEPT_T),
    ("kept_records: a results.json without its list not caught (the line says it could not be read)", SIG,
     "    except (OSError, ValueError, KeyError, TypeError):\n        return None",
     "    except (OSError, ValueError):\n        return None", KEPT_T),
    ("train-many kept: every file of a scene's folder counts as a finished scene", MANY,
     'done = sorted(p.parent.name for p in out.glob("*/*.json") if p.name in ("model.json", "scene_nerf.json"))',
     'done = sorted(p.parent.name for p in out.glob("*/*"))', MANY_T),
    # ------------------------------------------------------------------ demo.json's paths, view DIR
    ("demo_paths: relative to the working folder again", DEMO,
     "    base = out.resolve()\n    return {**{k: os.path.relpath(",
     "    base = Path.cwd()\n    return {**{k: os.path.relpath(", DEMO_T),
    ("read_demo: an old file (no paths key) read relative to its own folder", DEMO,
     'base = summary.parent if doc.get("paths") == PATHS_RULE else Path.cwd()', "base = summary.parent", DEMO_T),
    ("read_demo: the shipped model's name 'demo' resolved as a path", DEMO,
     'if isinstance(model, str) and doc.get("paths") == PATHS_RULE and model != "demo":',
     'if isinstance(model, str) and doc.get("paths") == PATHS_RULE:', DEMO_T),
    ("previous_demo: demo.json itself not among the previous demo's files", DEMO,
     'return {(Path(out) / DEMO_JSON).resolve(), doc["recording"], doc["history"]}',
     'return {doc["recording"], doc["history"]}', DEMO_T),
    ("view DIR: the user's --ref ignored for the demo's", VIEW,
     'args.ref, args.query = args.ref or doc["ref"], args.query or doc["query"]',
     'args.ref, args.query = doc["ref"], args.query or doc["query"]', DEMO_T),
    ("view DIR: the demo's options override the user's --option", VIEW,
     'args.option = [*dict(doc.get("options") or {}).items(), *args.option]',
     'args.option = [*args.option, *dict(doc.get("options") or {}).items()]', DEMO_T),
    ("view DIR: the user's --pairs replaced by the demo's", VIEW,
     "args.model, pairs = assets.model, pairs if pairs is not None else assets.pairs_csv",
     "args.model, pairs = assets.model, assets.pairs_csv", DEMO_T),
    # ------------------------------------------------------------------ library writers' overwrite=
    ("Recorder.save: overwrite= ignored (an existing file replaced)", EVENTS,
     'keep_existing("path", path, overwrite=overwrite, how="pass overwrite=True to replace it")\n        arrays',
     'keep_existing("path", path, overwrite=True, how="pass overwrite=True to replace it")\n        arrays', LIB_T),
    ("RerunSink: the existing file checked for a CompareSink's runs, not the sink itself", SINK,
     "        if parent is None:  # a CompareSink's runs share", "        if parent is not None:  # a CompareSink's runs share",
     LIB_T),
    ("compare_runs: any file of the folder counts as an output", REPORT,
     'keep_existing("out_dir", out_dir, overwrite=overwrite, inside=COMPARE_FILES,',
     'keep_existing("out_dir", out_dir, overwrite=overwrite,', LIB_T),
    ("demo_scene: the API's refusal names the command's flag", DEMO_DATA,
     'flag = "--overwrite" if keep.startswith("--") else "overwrite=True"', 'flag = "--overwrite"', LIB_T),
    ("demo_scene: overwrite= ignored", DEMO_DATA,
     'keep=None if overwrite else "folder")[0]', 'keep="folder")[0]', LIB_T),
    # ------------------------------------------------------------------ the train reports' counts
    ("first_rows: the cut's rows in the permutation's order, not sorted", VAL,
     "return np.sort(rows[order[:max(int(n), 0)]])", "return rows[order[:max(int(n), 0)]]", REP_T),
    ("first_rows: the order seeded by the count (cuts not nested)", VAL,
     "order = np.random.default_rng(seed).permutation(len(rows))",
     "order = np.random.default_rng(seed + int(n)).permutation(len(rows))", REP_T),
    ("held_out_pairs take: the cut drawn from the per-bin generator (later bins' draws change)", CROSS,
     "keep = np.random.default_rng([seed, k]).permutation(len(pairs))[:max(int(take), 0)]",
     "keep = rng.permutation(len(pairs))[:max(int(take), 0)]", REP_T),
    ("ReportBudget: scored records the asked count as used", TRAINING,
     "self.scored[name] = (n, int(wanted))", "self.scored[name] = (int(wanted), int(wanted))", REP_T),
    ("ReportBudget: without a budget the count is the least, not every unit", TRAINING,
     "        if self.seconds is None:\n            n = int(wanted)",
     "        if self.seconds is None:\n            n = int(min(wanted, max(least, 1)))", REP_T),
    ("scored_counts: the cross-view pairs counted as bins", TRAINING,
     'int(sum(cross["n"])) if isinstance(cross, dict)', 'len(cross["n"]) if isinstance(cross, dict)', REP_T),
    # ------------------------------------------------------------------ config_informational
    ("resume: a known key declared informational ignored", HARNESS,
     "    declared -= set(now) | OPTIONAL_CONFIG_KEYS\n", "", CFG_T),
    ("resume: a declared informational key still refused", HARNESS,
     "unknown = sorted(set(stored) - set(now) - OPTIONAL_CONFIG_KEYS - declared)",
     "unknown = sorted(set(stored) - set(now) - OPTIONAL_CONFIG_KEYS)", CFG_T),
    ("run_evaluation: config_informational not written", HARNESS,
     '"config_informational": list(INFORMATIONAL_CONFIG_KEYS),', '"config_informational": [],', CFG_T),
    # ------------------------------------------------------------------ _resumable_overrides
    ("train flags: a loss weight of 0 refused", TRAIN_CLI,
     "if value is not None and not (math.isfinite(value) and value >= 0):",
     "if value is not None and not (math.isfinite(value) and value > 0):", OVER_T),
    ("train flags: --frame-pose-warmup not taken", TRAIN_CLI,
     '"frame_pose_warmup": args.frame_pose_warmup, ', "", OVER_T),
    # ------------------------------------------------------------------ RerunSink's constructor
    ("RerunSink: the temporary kept when a Ctrl-C stops the constructor", SINK,
     "        except BaseException:\n            if parent is None and created:",
     "        except Exception:\n            if parent is None and created:", SINKC_T),
    ("RerunSink: a CompareSink run's failure removes its parent's temporary", SINK,
     "            if parent is None and created:\n                self.tmp_path.unlink",
     "            if created:\n                self.tmp_path.unlink", SINKC_T),
    # ------------------------------------------------------------------ the process-state check
    ("process-state check: the leak not put back (one leak fails every later test)", CONFTEST,
     "        restore_process_state(before)\n        pytest.fail", "        pytest.fail", PS_T),
    ("process-state check: MKL_ variables not read (session 18's leak unseen)", HELPERS,
     'STATE_ENV_PREFIXES = ("MKL_",', 'STATE_ENV_PREFIXES = (', PS_T),
    ("process-state check: a variable scikit-learn sets ignored whatever its value", HELPERS,
     "and not (k not in before and SET_ON_IMPORT.get(k[4:], \"unset\") == after[k])",
     "and not (k[4:] in SET_ON_IMPORT)", PS_T),
]
