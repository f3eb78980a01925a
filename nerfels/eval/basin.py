"""The convergence basin of one pair: starts perturbed over a grid of magnitudes.

A basin grid has ``N`` translation magnitudes ``t_i`` (metres) and ``N`` rotation
magnitudes ``r_j`` (degrees), evenly spaced from 0 to the maxima
(``grid_magnitudes``; a grid of 1 is the single cell at 0 and 0: the centre itself).  Cell ``(i, j)``
holds ``per_cell`` starts, each the centre pose (the pair's PnP pose) moved by
``nerfels.solve.joint.perturb_pose`` by exactly ``t_i`` metres and ``r_j`` degrees in
a direction drawn from the seed ``(seed, i, j, k)`` (``start_seed``), so every start
is a pure function of the config and its place in the grid.  ``solve_starts`` solves
each start to the end with the caller's solver (``nerfels basin``: the same matches,
one method built per start at its pose; the viewer's Basin tab: the same, with the
PnP stage reused) and yields ``run_record``s, one ``basin.json`` entry each with its
errors against the ground truth; ``cell_shares`` gives the share that converged
(within ``converged_t_m`` and ``converged_r_deg``) per cell, and ``basin_figure`` /
``plot_basin`` draw it as a heat map.

``solve_starts_in_workers`` solves the same starts on worker processes (``nerfels basin
--workers N``, ``nerfels.basin(workers=N)``): the first here, so that the ``nerfels``
method inverts and bakes its Nerfels once, then the others in spawned processes that get
a ``StartSolver`` (the method, its context with the pickled ``PnPMemo`` and
``InversionMemo``, the frames) once; its records are the serial ones pose for pose, in
the order they finish, and ``map_starts`` keeps them in start order (``run_index``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from nerfels._config import Config, setting
from nerfels.geometry.numpy_ops import pose_errors_np

BASIN_JSON = "basin.json"
BASIN_PNG = "basin.png"


@dataclass(frozen=True)
class BasinConfig(Config):
    """One basin grid.

    Attributes:
        grid: magnitudes per axis (``N``; ``N * N`` cells).
        max_t_m: the largest translation perturbation, metres (>= 0).
        max_r_deg: the largest rotation perturbation, degrees (in [0, 180]).
        per_cell: seeded starts per cell.
        seed: base seed of the starts' directions (>= 0).
        converged_t_m, converged_r_deg: a run converged when it succeeded and its final
            pose is within both of the ground truth (defaults 5 cm, 1 degree).
    """

    # grid and per_cell are bounded before any start runs: 25 x 25 x 20 = 12500 solves is
    # days of CPU already.
    grid: int = setting(5, integer=True, ge=1, le=25)
    max_t_m: float = setting(0.2, ge=0, unit="metres")
    max_r_deg: float = setting(10.0, ge=0, le=180, unit="degrees")
    per_cell: int = setting(3, integer=True, ge=1, le=20)
    seed: int = setting(0, integer=True, ge=0)
    converged_t_m: float = setting(0.05, gt=0, unit="metres")
    converged_r_deg: float = setting(1.0, gt=0, unit="degrees")


def check_basin_options(options: dict[str, Any], who: str = "a basin",
                        sizes: str = "its grid, largest translation and rotation") -> None:
    """ConfigError when a method's ``options`` perturb the start themselves
    (``init_perturb_m`` / ``init_perturb_deg``): ``who`` (the basin) sets every start by
    ``sizes``."""
    from nerfels.errors import ConfigError

    given = sorted({"init_perturb_m", "init_perturb_deg"} & set(options))
    if given:
        raise ConfigError(f"option {'/'.join(given)}: {who} perturbs the start itself ({sizes})")


def grid_magnitudes(config: BasinConfig) -> tuple[np.ndarray, np.ndarray]:
    """(translations ``[N]`` metres, rotations ``[N]`` degrees): ``linspace(0, max, N)``,
    whose first entry is 0: for ``N = 1`` the centre itself (the start, unperturbed)."""
    if config.grid == 1:
        return np.zeros(1), np.zeros(1)
    return np.linspace(0.0, config.max_t_m, config.grid), np.linspace(0.0, config.max_r_deg, config.grid)


def start_seed(config: BasinConfig, i_t: int, i_r: int, k: int) -> tuple[int, int, int, int]:
    """The seed of start ``k`` of cell ``(i_t, i_r)`` (``numpy.random.default_rng`` takes it)."""
    return (config.seed, int(i_t), int(i_r), int(k))


@dataclass(frozen=True, eq=False)
class BasinStart:
    """One start of the grid.

    Attributes:
        i_t, i_r: the cell (translation index, rotation index); k: the start in it.
        t_init_m, r_init_deg: the cell's magnitudes (the start's distance from the centre).
        seed: ``start_seed(config, i_t, i_r, k)``.
        T_query_ref_init: ``[4, 4]`` the centre moved by exactly those magnitudes.
    """

    i_t: int
    i_r: int
    k: int
    t_init_m: float
    r_init_deg: float
    seed: tuple[int, int, int, int]
    T_query_ref_init: np.ndarray  # [4, 4]


def basin_starts(T_center: np.ndarray,  # [4, 4] the PnP pose
                 config: BasinConfig) -> list[BasinStart]:
    """Every start of the grid around ``T_center``, cell by cell (translation major),
    ``per_cell`` per cell."""
    from nerfels.solve.joint import perturb_pose  # torch: not loaded by merely reading a config

    ts, rs = grid_magnitudes(config)
    out = []
    for i_t, t in enumerate(ts):
        for i_r, r in enumerate(rs):
            for k in range(config.per_cell):
                seed = start_seed(config, i_t, i_r, k)
                out.append(BasinStart(i_t, i_r, k, float(t), float(r), seed,
                                      perturb_pose(T_center, float(t), float(r), seed)))
    return out


def run_record(start: BasinStart, status: str, reason: str | None, T_query_ref: np.ndarray | None,  # [4, 4]
               seconds: float, T_query_ref_gt: np.ndarray,  # [4, 4]
               config: BasinConfig) -> dict[str, Any]:
    """One ``basin.json`` run: the start (cell, magnitudes, seed, pose), the outcome
    (``status``, ``reason``, final pose, ``seconds``), its errors against
    ``T_query_ref_gt`` (None for a failed run or a non-finite pose) and ``converged``."""
    t_err = r_err = None
    if status == "ok" and T_query_ref is not None and np.isfinite(T_query_ref).all():
        t_err, r_err = pose_errors_np(T_query_ref, T_query_ref_gt)
    ok = t_err is not None and t_err <= config.converged_t_m and r_err <= config.converged_r_deg
    return {
        "t_init_m": start.t_init_m, "r_init_deg": start.r_init_deg, "cell": [start.i_t, start.i_r], "k": start.k,
        "seed": list(start.seed), "t_err_m": t_err, "r_err_deg": r_err, "converged": bool(ok),
        "status": status, "reason": reason, "seconds": float(seconds),
        "T_query_ref_init": np.asarray(start.T_query_ref_init).tolist(),
        "T_query_ref": None if T_query_ref is None else np.asarray(T_query_ref, np.float64).tolist(),
    }


def solve_starts(starts: Iterable[BasinStart], solve: Callable[[BasinStart], Any],
                 T_query_ref_gt: np.ndarray,  # [4, 4]
                 config: BasinConfig) -> Iterator[dict[str, Any]]:
    """Solve every start in order and yield its ``run_record`` as it finishes.

    ``solve(start)`` runs the method from ``start.T_query_ref_init`` to the end and
    returns its ``PoseResult`` (``status``, ``reason``, ``T_query_ref``); the record's
    ``seconds`` are its wall time.  A caller stops early by not asking for the next
    record (Ctrl-C, a Stop button): the yielded ones are complete."""
    for start in starts:
        t0 = time.perf_counter()
        result = solve(start)
        yield run_record(start, result.status, result.reason, result.T_query_ref, time.perf_counter() - t0,
                         T_query_ref_gt, config)


def start_index(cell: Sequence[int], k: int, config: BasinConfig) -> int:
    """The place in ``basin_starts``' order of start ``k`` of ``cell`` (``(i_t, i_r)``):
    a run record sorts by it (``run_index``) into the order ``solve_starts`` yields."""
    i_t, i_r = (int(c) for c in cell)
    return (i_t * config.grid + i_r) * config.per_cell + int(k)


def run_index(record: dict, config: BasinConfig) -> int:
    """``start_index`` of a ``run_record``."""
    return start_index(record["cell"], record["k"], config)


@dataclass(frozen=True, eq=False)
class StartSolver:
    """Solves one basin start: the registered method ``method`` built on ``context`` at
    the start's pose (``MethodContext.initial_pose``) and run on ``ref`` -> ``query``.

    Picklable with what it holds, so that a worker process gets everything once: the
    frames, the context with its ``pnp_memo`` (the pair's matches and PnP) and its
    ``inversion_memo`` (the Nerfels and their bake, once the first start filled it).

    Attributes:
        method: the registered method's name.
        context: the ``MethodContext`` (its ``pnp_memo`` holds the matches every start reuses).
        ref, query: the pair's frames.
        method_module: ``(module, file)`` a fresh process imports to register a method
            defined outside nerfels (``pair_solver._registering_module``), or None.
    """

    method: str
    context: Any  # MethodContext
    ref: Any  # Frame
    query: Any  # Frame
    method_module: tuple[str, str | None] | None = None

    def __call__(self, start: BasinStart, observers: Sequence[Any] = ()) -> Any:
        """The method's ``PoseResult`` from ``start.T_query_ref_init``."""
        import dataclasses

        from nerfels.methods import get_method

        context = dataclasses.replace(self.context, initial_pose=start.T_query_ref_init)
        return get_method(self.method, context).estimate(self.ref, self.query, observers=list(observers))

    def warm(self) -> None:
        """Build the method once, solving nothing: a fresh process's imports (torch, the
        method's modules) and a model's first load are then not timed as its first start's."""
        from nerfels.methods import get_method

        get_method(self.method, self.context)


# This process's start solver when it is one of a basin's workers (``_init_start_worker``),
# or the error that kept it from being built (handed back for every start).
_START_SOLVER: StartSolver | None = None
_START_ERROR: list[Any] = [None]


def _init_start_worker(solver: StartSolver, threads: int) -> None:
    """A basin worker's entry point: the thread limits, the main process's signals
    ignored (it stops the workers; ``harness._ignore_main_process_signals``: a worker also
    ends with its parent), the method's module, then the solver warmed (``StartSolver.warm``)
    and held for the tasks."""
    global _START_SOLVER
    from nerfels.eval.harness import _ignore_main_process_signals
    from nerfels.eval.pair_solver import _error_payload, _import_registering_module
    from nerfels.numerics import set_threads

    set_threads(threads, opencv=True)
    _ignore_main_process_signals()
    try:
        if solver.method_module is not None:
            _import_registering_module(solver.method_module)
        solver.warm()
        _START_SOLVER = solver
    except BaseException as exc:  # noqa: BLE001 - a raising initializer breaks the pool with no message
        _START_ERROR[0] = _error_payload(exc)


def _solve_start_in_worker(start: BasinStart) -> tuple[str, Any]:
    """``("ok", (status, reason, T_query_ref, seconds))`` of one start, or ``("error",
    payload)`` (``pair_solver._error_payload``: raised in the main process as in a serial run)."""
    from nerfels.eval.pair_solver import _error_payload

    if _START_ERROR[0] is not None:
        return "error", _START_ERROR[0]
    try:
        t0 = time.perf_counter()
        result = _START_SOLVER(start)
        return "ok", (result.status, result.reason, result.T_query_ref, time.perf_counter() - t0)
    except BaseException as exc:  # noqa: BLE001 - handed back to the main process
        return "error", _error_payload(exc)


def solve_starts_in_workers(starts: Sequence[BasinStart], solver: StartSolver,
                            T_query_ref_gt: np.ndarray,  # [4, 4]
                            config: BasinConfig, workers: int, threads: int = 1) -> Iterator[dict[str, Any]]:
    """``solve_starts`` on ``workers`` processes: the same records, yielded as they finish
    (not in start order: each names its cell and ``k``; ``run_index`` sorts them).

    The first start runs here, so that the ``nerfels`` method inverts and bakes its
    Nerfels once into ``solver.context.inversion_memo`` (its ``pnp_memo`` already holds
    the matches and PnP); then ``workers`` spawned processes (``threads`` torch threads
    each) get the solver with both memos once, at their start, and solve the others.
    Each start's answer is the serial run's pose for pose: every start is built from
    the same context and memos, its randomness seeded by the pair and the start.

    Closing the generator (a consumer's Ctrl-C or Stop, an error) kills the workers at
    once (they hold nothing to save; they ignore SIGINT / SIGTERM, which are the main
    process's) and waits for them: none is left behind."""
    from nerfels.eval.harness import pool_results

    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        from nerfels.errors import ConfigError

        raise ConfigError(f"workers must be an integer >= 1, got {workers!r}")
    starts = list(starts)
    if workers == 1 or len(starts) <= 1:
        yield from solve_starts(starts, solver, T_query_ref_gt, config)
        return
    yield from solve_starts(starts[:1], solver, T_query_ref_gt, config)  # inverts and bakes, once
    rest = starts[1:]
    results = pool_results(rest, _solve_start_in_worker, min(workers, len(rest)), _init_start_worker, (solver, threads),
                           broken="a basin worker process ended abruptly (killed, or out of memory?); the runs "
                                  "finished before are kept",
                           order=lambda st: start_index((st.i_t, st.i_r), st.k, config))
    try:
        for st, (status, reason, T, seconds) in results:
            yield run_record(st, status, reason, T, seconds, T_query_ref_gt, config)
    finally:
        results.close()  # closed (Ctrl-C, Stop, an error): the workers killed and waited for


def map_starts(starts: Sequence[BasinStart], solver: StartSolver, T_query_ref_gt: np.ndarray,  # [4, 4]
               config: BasinConfig, workers: int = 1, threads: int = 1,
               on_run: Callable[[list[dict], dict], Any] | None = None,
               solve: Callable[[BasinStart], Any] | None = None) -> list[dict[str, Any]]:
    """Every start solved (``solve_starts_in_workers``; ``solve`` instead of ``solver`` in
    a serial run that observes each start, ``nerfels basin --record``): the records in
    start order.  ``on_run(runs, record)`` after each, ``runs`` the finished ones in start
    order (write them then: an interruption keeps them).  Ctrl-C ends it within the
    start being solved here, or at once with workers (killed and waited for)."""
    if solve is not None and workers != 1:
        from nerfels.errors import ConfigError

        raise ConfigError("a basin that observes every start runs them in this process: workers must be 1")
    runs: list[dict] = []
    records = (solve_starts(starts, solve, T_query_ref_gt, config) if solve is not None
               else solve_starts_in_workers(starts, solver, T_query_ref_gt, config, workers, threads))
    try:
        for record in records:
            at = run_index(record, config)
            i = len(runs)
            while i > 0 and run_index(runs[i - 1], config) > at:
                i -= 1
            runs.insert(i, record)
            if on_run is not None:
                on_run(runs, record)
    finally:
        records.close()  # the workers killed and waited for, also when on_run or the consumer is interrupted
    return runs


def cell_shares(runs: Sequence[dict], config: BasinConfig) -> tuple[np.ndarray, np.ndarray]:
    """(share converged ``[N_t, N_r]``, NaN where a cell has no run yet; runs per cell
    ``[N_t, N_r]`` int) of ``run_record`` entries."""
    n = np.zeros((config.grid, config.grid), int)
    ok = np.zeros((config.grid, config.grid), int)
    for run in runs:
        i_t, i_r = run["cell"]
        n[i_t, i_r] += 1
        ok[i_t, i_r] += bool(run["converged"])
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(n > 0, ok / np.maximum(n, 1), np.nan)
    return share, n


def basin_document(method: str, config: BasinConfig, runs: Sequence[dict], complete: bool,
                   **about: Any) -> dict[str, Any]:
    """The ``basin.json`` object: ``method``, the config, the grid's magnitudes, the
    per-cell shares, whether every start ran (``complete``), ``about`` (pair, features,
    options, poses) and ``runs``."""
    ts, rs = grid_magnitudes(config)
    share, n = cell_shares(runs, config)
    return {"method": method, **about, "config": config.to_dict(),
            "grid": {"t_init_m": ts.tolist(), "r_init_deg": rs.tolist()},
            "share_converged": share, "runs_per_cell": n, "complete": bool(complete), "runs": list(runs)}


CENTRE_KEY = "T_query_ref_start"
"""The ``basin.json`` key of the grid's centre (PnP's pose, ``--start gt``'s truth or a start
file's pose: the document's ``start`` says which), its errors under ``start_errors``."""


def basin_centre(doc: dict) -> tuple[np.ndarray, dict[str, float]]:
    """``(T [4, 4], errors)``: the grid's centre of a ``basin.json`` document and its
    ``t_err_m`` / ``r_err_deg`` against the truth.  Reads :data:`CENTRE_KEY` /
    ``start_errors``, or, in a file written before they were named so, ``T_query_ref_pnp`` /
    ``pnp_errors`` (which held the centre whatever the start)."""
    from nerfels.errors import ConfigError

    for key, err in ((CENTRE_KEY, "start_errors"), ("T_query_ref_pnp", "pnp_errors")):
        if key in doc:
            T = np.asarray(doc[key], np.float64)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ConfigError(f"basin.json: {key} must be a finite 4 x 4 pose, got shape {T.shape}")
            return T, dict(doc.get(err, {}))
    raise ConfigError(f"basin.json: no grid centre ({CENTRE_KEY}, or T_query_ref_pnp in an older file)")


def basin_figure(doc: dict, size_px: tuple[int, int] = (640, 560), dpi: int = 100):
    """The heat map of ``doc["share_converged"]`` (a ``basin_document``, complete or
    not) as a matplotlib ``Figure`` on an Agg canvas: translation magnitude across,
    rotation magnitude up, each cell labelled converged/run, a cell without a run yet
    blank; the thresholds in the title."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    config = BasinConfig.from_dict(doc["config"])
    share, n = cell_shares(doc["runs"], config)
    ts, rs = (np.asarray(doc["grid"][k], float) for k in ("t_init_m", "r_init_deg"))
    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    # rows: rotation, columns: translation; a cell without a run yet stays blank (NaN)
    im = ax.imshow(share.T, origin="lower", cmap="viridis", vmin=0.0, vmax=1.0, aspect="auto")
    for i_t in range(config.grid):
        for i_r in range(config.grid):
            if n[i_t, i_r]:
                converged = int(round(share[i_t, i_r] * n[i_t, i_r]))
                ax.text(i_t, i_r, f"{converged}/{n[i_t, i_r]}", ha="center", va="center",
                        color="white" if share[i_t, i_r] < 0.6 else "black", fontsize="small")
    ax.set_xticks(range(config.grid), [f"{100 * t:.3g}" for t in ts])
    ax.set_yticks(range(config.grid), [f"{r:.3g}" for r in rs])
    ax.set(xlabel="start translation perturbation (cm)", ylabel="start rotation perturbation (deg)")
    pair = f" {doc['ref']} -> {doc['query']}" if "ref" in doc and "query" in doc else ""
    ax.set_title(f"{doc['method']}{pair}: share converged\n(final error <= {100 * config.converged_t_m:g} cm "
                 f"and <= {config.converged_r_deg:g} deg; {len(doc['runs'])} runs)", fontsize="medium")
    fig.colorbar(im, ax=ax, label="share converged")
    fig.tight_layout()
    return fig


def preload_figure() -> None:
    """Import matplotlib's figure and Agg canvas in a background thread, now: a map
    imports them to draw ``basin.png`` at its end anyway, and an interrupted one then
    draws at once (the import alone is most of a second, several under load)."""
    import threading

    def load() -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: F401
        from matplotlib.figure import Figure  # noqa: F401

    threading.Thread(target=load, daemon=True, name="nerfels-basin-figure").start()


def basin_image(doc: dict, size_px: tuple[int, int] = (640, 560), dpi: int = 100) -> np.ndarray:
    """``[H, W, 3]`` uint8: ``basin_figure`` rendered (``size_px`` = (W, H))."""
    fig = basin_figure(doc, size_px, dpi)
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def plot_basin(doc: dict, path: str | Path, size_px: tuple[int, int] = (640, 560), dpi: int = 100) -> None:
    """``basin_figure`` written atomically to ``path`` as a ``size_px`` PNG."""
    from nerfels.atomic import atomic_write

    fig = basin_figure(doc, size_px, dpi)
    with atomic_write(path, "wb") as f:
        fig.savefig(f, dpi=dpi, format="png")


__all__ = ["BASIN_JSON", "BASIN_PNG", "CENTRE_KEY", "basin_centre", "BasinConfig", "BasinStart", "grid_magnitudes", "start_seed", "basin_starts",
           "run_record", "solve_starts", "start_index", "run_index", "StartSolver", "solve_starts_in_workers",
           "map_starts", "preload_figure", "check_basin_options", "cell_shares", "basin_document", "basin_figure",
           "basin_image", "plot_basin"]
