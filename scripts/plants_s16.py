"""Session 16's planted bugs (docs/testing.md, "Session 16"): the behaviour each test made
machine-speed independent this session guards (a second Run refused while a solve runs, the
slider and status line following a solve, a client's Run not starved by a flood, bad values
refused, the iteration bound, workers that ignore the main process's signals and are killed
at a stop, Ray's deferred signals), planted to show the rewritten test still sees it broken
(whole files where a ``-k`` selection of one viewer test ends in a C++ ``terminate`` at the
interpreter's exit, exit status 134, also on main: a clean run that fails is ``BROKEN``);
and the five boundary fixes of session 15's leftovers (``blur_sigmas``' length, numpy integers
in ``SynthConfig``, ``basin``'s start-file reason, JSON booleans in a start matrix, what a
size bound's refusal says more would cost).  Each with the test files (a ``-kEXPR`` to pick
the tests) that cover it.

    python scripts/plant_bug.py --batch scripts/plants_s16.py [--only SUBSTRING]

Each entry: ``(where, file, old text, new text, test files)``.
"""

CTRL = "nerfels_viz/viser_app/controller.py"
MISUSE = "tests/viz/test_viewer_misuse.py"
LOAD = "tests/viz/test_viewer_load.py"
HARNESS = "nerfels/eval/harness.py"

PLANTS = [
    # ------------------------------------------------------------------ the viewer, held or paced
    ("viewer: a second Run while a solve runs starts another solve", CTRL,
     "            if self.worker is not None and self.worker.running:\n"
     "                raise SolveBusy(f\"a solve is already running",
     "            if False:\n"
     "                raise SolveBusy(f\"a solve is already running",
     [MISUSE, "tests/viz/test_viser_app.py", "-kworker_solve or two_clients"]),
    ("viewer: a Run while a compare runs is not refused", CTRL,
     'self._refuse_if_busy("run")', "pass", ["tests/viz/test_viser_compare.py"]),
    ("viewer: the step slider does not follow the running solve", CTRL,
     'if len(tl) and self.gui["follow"].value:', "if False:", [LOAD]),
    ("viewer: no live status line while a solve runs", CTRL,
     "self._status(live_status(self._run_head, tl, time.perf_counter() - w.started))", "pass",
     [LOAD]),
    ("viewer: every client's callbacks coalesced under one key (a flood starves Run)", CTRL,
     'key = getattr(getattr(target, "_impl", None), "uuid", None) or id(target)', 'key = "every element"',
     [LOAD]),
    ("viewer: Run reads the app's default options, not the form's", CTRL,
     "self.run(options=self.gui_options(), T_query_ref_init=init)", "self.run(options=None, T_query_ref_init=init)",
     [MISUSE, "-kbad_values"]),
    ("viewer: the iteration bound 10000 raised to 1e8", "nerfels/methods/options.py",
     '"iters": (10000, ', '"iters": (100000000, ', ["tests/viz/test_viewer_websocket_bounds.py", "-kiterations"]),
    # ------------------------------------------------------------------ workers and signals, held
    ("workers: a stop terminates the basin's workers (they ignore SIGTERM) instead of killing them", HARNESS,
     "proc.kill()", "proc.terminate()", ["tests/eval/test_basin_workers.py", "-ksignal_stops and 15"]),
    ("workers: an eval worker keeps the default handlers of the main process's signals", HARNESS,
     "signal.signal(signum, signal.SIG_IGN)", "signal.signal(signum, signal.SIG_DFL)",
     ["tests/cli/test_signals.py", "tests/eval/test_harness.py", "-kgroup or ignores_the_main"]),
    ("workers: the pool (and its resource tracker) started with the main process's signals unblocked", HARNESS,
     "    with _main_process_signals_blocked():  # the pool's queues start the resource tracker",
     "    if True:  # the pool's queues start the resource tracker", ["tests/cli/test_signals.py", "-kgroup"]),
    ("ray: a deferred signal not delivered while the driver waits for tasks", "nerfels/eval/ray_backend.py",
     "            deliver_deferred_signals()\n            done, _ = ray.wait(",
     "            done, _ = ray.wait(", ["tests/eval/test_ray_backend.py", "-ksigterm_mid_run"]),
    # ------------------------------------------------------------------ session 15's leftovers
    ("blur_sigmas: no bound on the number of levels", "nerfels/solve/joint.py",
     "if isinstance(self.blur_sigmas, tuple) and len(self.blur_sigmas) > BLUR_LEVELS_MAX:",
     "if False:", ["tests/solve/test_coarse_to_fine.py"]),
    ("blur_sigmas: the bound one level short (8 refused)", "nerfels/solve/joint.py",
     "len(self.blur_sigmas) > BLUR_LEVELS_MAX:", "len(self.blur_sigmas) >= BLUR_LEVELS_MAX:",
     ["tests/solve/test_coarse_to_fine.py"]),
    ("synth: a numpy integer kept as numpy (not a Python int)", "nerfels/data/synth.py",
     "object.__setattr__(self, name, int(value))", "pass", ["tests/data/test_synth.py"]),
    ("synth: a boolean taken as an integer", "nerfels/data/synth.py",
     "or isinstance(value, bool):  # (np.bool_", "or False:  # (np.bool_", ["tests/data/test_synth.py"]),
    ("basin: a start file lacking the pair reported as PnP's failure", "nerfels/pipeline.py",
     'if start not in START_POSES and st.pnp.reason.startswith(f"--start {start}: "):',
     "if False:", ["tests/cli/test_start_file.py"]),
    ("start file: booleans looked for in the outer list only", "nerfels/methods/pnp.py",
     "return any(_holds_a_boolean(v) for v in value)",
     "return any(isinstance(v, (bool, np.bool_)) for v in value)", ["tests/cli/test_start_file.py"]),
    ("size bounds: every refusal says memory", "nerfels/methods/options.py",
     "{SIZE_COSTS.get(name, 'larger sizes exhaust memory')}", "larger sizes exhaust memory",
     ["tests/methods/test_size_bounds.py"]),
]
