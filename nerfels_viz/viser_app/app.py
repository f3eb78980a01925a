"""The viser browser app: pick a pair, run a method, step through its solve.

``ViewerApp`` serves one page (``app.url``).  The 3D scene lives in the **reference
camera frame** (OpenCV axes, so the scene's up is ``-y``), the frame the solver works
in; the reference camera sits at the origin and a query camera at ``inv(T_query_ref)``.
Scene nodes (``SCENE_NODES``; ``app.nodes`` maps each name to its viser handle):

- ``/world/points``: the reference depth as a coloured point cloud (subsampled);
- ``/world/ref``, ``/world/query_gt``: camera frustums with their images (the
  ground-truth query only where the sequence has poses);
- ``/world/query_init``: the initial (PnP) pose of the current run, no image;
- ``/world/query_est``: the estimated query camera at the selected step, with the
  query image;
- ``/world/query_drag``: a transform gizmo, with a child frustum ``/world/query_drag/camera``,
  to drag an initial pose; with "start from the gizmo" ticked the next run starts
  there instead of at PnP (``worker.FixedInitialPose``);
- ``/world/nerfels/<i>``: Nerfel ``i``'s sphere at its pose at the selected step;
- ``/world/hypotheses``: the centres of the current inversion's hypotheses.

GUI (``app.gui`` maps names to handles): pair (``pair`` dropdown from the pairs CSV,
``ref`` / ``query`` text), ``method``, ``features``, ``options`` (``KEY=VALUE, ...``),
``from_gizmo``, ``run``; the ``step`` slider over the global step index of
``state.Timeline`` (every inversion step of every Nerfel, then every refine step),
``play`` / ``fps`` / ``follow``; plots (``loss``, ``pose_error``, ``inversion_loss``,
uPlot); per Nerfel a strip image observed | rendered | planar | residual
(``strip/<i>``; the planar column, for the ``nerfels`` method's refinement only, is
``state.planar_at_pixels`` at the step's pose; residuals on the fixed colour range of
``rerun_sink.residual_colours``); the model's code t-SNE with the recovered Nerfels'
nearest training codes marked (``tsne``).

A solve runs in a ``worker.SolveWorker`` thread; a poll thread turns its events into
the timeline and updates the GUI inside ``server.atomic()``, so the page keeps
answering while the solver works.  One solve at a time: every client shares the app,
and a client pressing **Run** (or changing the pair) while a solve runs is told so in
a notification of its own, the status line keeps showing the running solve.

Serving: the app has no authentication; anyone who reaches the port can see the
sequence and start solves.  Everything the server needs is checked before it binds
(method, features, options, model, frames, pairs, history, host, port: ConfigError),
a port in use is an error (``port=0`` picks a free one; viser itself would silently
serve on the next port), ``app.bind`` lists the real bound addresses and
``app.exposure_warning`` says when they are not loopback only.  viser's share-URL
tunnel (a public URL through share.viser.studio, asked for by any client's message)
is refused and its button hidden.
"""

from __future__ import annotations

import ipaddress
import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import viser
import viser.transforms as vtf

from nerfels.errors import ConfigError, DatasetError
from nerfels.geometry.numpy_ops import invert_pose, pose_errors_np, relative_pose
from nerfels.solve.events import Recorder
from nerfels_viz.rerun_sink import depth_points, residual_colours, to_uint8
from nerfels_viz.viser_app.state import INVERSION, REFINE, PatchView, Timeline, planar_at_pixels
from nerfels_viz.viser_app.worker import SolveWorker, build_method


class SolveBusy(ConfigError):
    """Refused because a solve is running (told to the asking client only)."""

SCENE_NODES = ("/world/points", "/world/ref", "/world/query_gt", "/world/query_init", "/world/query_est",
               "/world/query_drag", "/world/query_drag/camera", "/world/nerfels/<i>", "/world/hypotheses")
"""The documented scene node names (module docstring); ``<i>`` is a Nerfel index."""

COLOURS = {"ref": (80, 160, 255), "query_gt": (60, 200, 60), "query_init": (200, 60, 200),
           "query_est": (255, 140, 0), "drag": (230, 230, 40), "nerfel": (255, 200, 0)}
RESIDUAL_RANGE = 0.25  # colours in [0, 1]: the same as RerunSink's default
STRIP_HEIGHT = 64  # pixels of each strip panel in the GUI
MAX_POINTS = 20000
FRUSTUM_IMAGE_WIDTH = 160


def parse_options(text: str) -> dict[str, str]:
    """``"iters=100, n_select=4"`` -> ``{"iters": "100", "n_select": "4"}``; ConfigError on a bad item."""
    out: dict[str, str] = {}
    for item in (t.strip() for t in text.replace(";", ",").split(",")):
        if not item:
            continue
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"option {item!r}: expected KEY=VALUE (e.g. iters=100)")
        out[key.strip()] = value.strip()
    return out


def check_keypoint_noise(value: float) -> float:
    """``value`` as a float; ConfigError unless it is a finite number >= 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not (np.isfinite(v) and v >= 0):
        raise ConfigError(f"keypoint_noise_px must be a finite number >= 0, got {value!r}")
    return v


def _address_text(address: str, port: int) -> str:
    """``127.0.0.1:8080`` / ``[::1]:8080``."""
    return f"[{address}]:{port}" if ":" in address else f"{address}:{port}"


def check_bind(host: str, port: int) -> list[str]:
    """The addresses a server on ``host``:``port`` binds, each checked by binding it once.

    The same sockets asyncio's ``create_server`` (under viser) opens: one per passive
    ``getaddrinfo`` result, ``SO_REUSEADDR`` (a port in TIME_WAIT is free) and IPv6-only
    IPv6 sockets.  ConfigError naming the host and port when the host does not resolve or
    an address cannot be bound (in use, not permitted, not this machine's): viser would
    instead try the next port, up to 1000 times, and hang when none binds.
    """
    if not 0 <= int(port) <= 65535:
        raise ConfigError(f"port must be in 0..65535, got {port}")
    try:
        infos = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError) as exc:
        raise ConfigError(f"host {host!r}: cannot resolve it ({exc})") from None
    out: list[str] = []
    for family, kind, proto, _, addr in infos:
        if addr[0] in out:
            continue
        with socket.socket(family, kind, proto) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if family == socket.AF_INET6:
                s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            try:
                s.bind(addr)
            except OSError as exc:
                hint = "; pick another port, or port 0 for a free one" if port else ""
                raise ConfigError(f"cannot serve on {_address_text(addr[0], port)} (host {host!r}): "
                                  f"{exc.strerror or exc}{hint}") from None
        out.append(addr[0])
    return out


def is_loopback(address: str) -> bool:
    """Whether ``address`` (an IP literal, maybe with an IPv6 ``%zone``) is a loopback address."""
    return ipaddress.ip_address(address.split("%")[0]).is_loopback


def exposure_warning(bind: list[str], port: int) -> str | None:
    """None when every address in ``bind`` is loopback, else a sentence on what that exposes."""
    if all(is_loopback(a) for a in bind):
        return None
    where = ", ".join(_address_text(a, port) for a in bind)
    return (f"listening on {where}, not only on loopback: the app has no authentication, so anyone who can "
            "reach this port can see the sequence and start solves")


class _LocalViserServer(viser.ViserServer):
    """A ``ViserServer`` that refuses share-URL requests: any client may send one, and the
    tunnel it opens would put this unauthenticated app on a public URL."""

    def request_share_url(self, verbose: bool = True) -> None:
        return None


def pose_to_viser(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # [4, 4] -> ([4] wxyz, [3] position)
    """(``wxyz``, ``position``) of a pose ``T_parent_node`` for a viser scene node."""
    T = np.asarray(T, np.float64)
    return vtf.SO3.from_matrix(T[:3, :3]).wxyz, T[:3, 3].copy()


def viser_to_pose(wxyz: np.ndarray, position: np.ndarray) -> np.ndarray:  # -> [4, 4]
    """The ``[4, 4]`` pose of a viser node's ``wxyz`` / ``position``."""
    T = np.eye(4)
    T[:3, :3] = vtf.SO3(np.asarray(wxyz, np.float64)).as_matrix()
    T[:3, 3] = position
    return T


def _small(rgb: np.ndarray, width: int = FRUSTUM_IMAGE_WIDTH) -> np.ndarray:
    """``rgb`` subsampled by an integer stride to at most ``width`` columns (bandwidth)."""
    s = max(1, int(np.ceil(rgb.shape[1] / width)))
    return np.ascontiguousarray(rgb[::s, ::s])


def _panel(img: np.ndarray, height: int = STRIP_HEIGHT) -> np.ndarray:
    """``[h, w, 3]`` uint8 enlarged by an integer factor (nearest) to about ``height`` rows."""
    f = max(1, height // max(1, img.shape[0]))
    return np.repeat(np.repeat(img, f, 0), f, 1)


def strip_image(view: PatchView, planar: np.ndarray | None = None,  # [h, w, 3] in [0, 1]
                planar_mask: np.ndarray | None = None) -> np.ndarray:
    """``[H, W, 3]`` uint8: observed | rendered | (planar |) residual, 2 px apart."""
    panels = [to_uint8(view.observed), to_uint8(view.rendered)]
    if planar is not None:
        p = to_uint8(planar)
        if planar_mask is not None:
            p[~planar_mask] = 96
        panels.append(p)
    panels.append(residual_colours(view.residual, view.mask, RESIDUAL_RANGE))
    panels = [_panel(p) for p in panels]
    gap = np.full((panels[0].shape[0], 2, 3), 255, np.uint8)
    out = [panels[0]]
    for p in panels[1:]:
        out += [gap, p]
    return np.concatenate(out, 1)


def tsne_image(xy: np.ndarray,  # [N, 2] t-SNE of the training codes
               nearest: dict[int, int]) -> np.ndarray:
    """``[H, W, 3]`` uint8 plot of the codes' t-SNE, recovered Nerfels' nearest codes marked."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # no global backend switch
    from matplotlib.figure import Figure

    fig = Figure(figsize=(3.2, 3.0), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.02, 0.02, 0.96, 0.9))
    ax.scatter(xy[:, 0], xy[:, 1], s=4, c="#999999")
    for i, c in sorted(nearest.items()):
        ax.scatter([xy[c, 0]], [xy[c, 1]], s=40, c="#ffc800", edgecolors="k", linewidths=0.8)
        ax.annotate(str(i), xy[c], textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_title("codes (t-SNE); marked: Nerfels' nearest", fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _available_methods() -> list[str]:
    from nerfels.methods import available_methods

    return available_methods()


def _available_features() -> list[str]:
    from nerfels.features import PRESETS

    return list(PRESETS)


class ViewerApp:
    """The viser app (module docstring).

    Args:
        dataset: a sequence folder (``nerfels.data.readers.open_sequence``).
        model: ``model.pt`` for the ``nerfels`` method (its radius draws the Nerfel
            spheres; ``MODEL.tsne.npy`` beside it, when present, the code t-SNE).
        pairs_csv: a pairs CSV (``nerfels pairs``) for the pair dropdown.
        history: a ``Recorder`` or its ``.npz`` to show at start without solving; needs
            ``ref`` and ``query`` (the pair it was solved on).
        ref, query: frame names (or indices) of the initial pair.
        method, features, options: the GUI's defaults for a run.
        keypoint_noise_px: the GUI's default std (px) of the noise on query keypoints,
            ``gt`` features only (the paper's synthetic experiment).
        host, port: where to serve; ``port=0`` picks a free port, a port in use is a
            ConfigError.  Any host other than a loopback address lets every machine that
            reaches it use the app, which has no authentication (``exposure_warning``).
        threads: torch threads of a solve (1: the cores are shared).

    Every argument is checked before the server starts (ConfigError or DatasetError,
    nothing served): the default method is built once with the options, the model and
    the features, and every frame named (``ref``, ``query``, the pairs CSV) is looked up.
    """

    def __init__(self, dataset: str | Path, model: str | Path | None = None, pairs_csv: str | Path | None = None,
                 history: str | Path | Recorder | None = None, ref: str | None = None, query: str | None = None,
                 method: str = "nerfels", features: str = "sift", options: dict | None = None,
                 host: str = "127.0.0.1", port: int = 8080, threads: int = 1, keypoint_noise_px: float = 0.0):
        from nerfels.cli.solve import find_frame
        from nerfels.data.readers import open_sequence

        self.seq = open_sequence(dataset)
        self.model_path = Path(model) if model is not None else None
        self.radius: float | None = None
        self.tsne: np.ndarray | None = None  # [N, 2]
        if self.model_path is not None:
            self._load_model(self.model_path)
        self.pairs = []
        if pairs_csv is not None:
            from nerfels.data.pairs import read_pairs_csv

            self.pairs = read_pairs_csv(pairs_csv)
            for p in self.pairs:
                try:
                    find_frame(self.seq, p.ref), find_frame(self.seq, p.query)
                except ConfigError as exc:
                    raise ConfigError(f"{pairs_csv}: pair {p.ref} -> {p.query}: {exc}") from None
        methods, feats = _available_methods(), _available_features()
        if method not in methods:
            raise ConfigError(f"unknown method {method!r}; available: {', '.join(methods)}")
        if features not in feats:
            raise ConfigError(f"unknown feature preset {features!r}; available: {', '.join(feats)}")
        if (ref is None) != (query is None):
            raise ConfigError("ref and query go together")
        if history is not None and ref is None:
            raise ConfigError("a history needs the pair it was solved on: pass ref and query")
        if history is not None and not isinstance(history, Recorder):
            history = Recorder.load(history)
        if threads < 1:
            raise ConfigError(f"threads must be >= 1, got {threads}")
        self.threads = int(threads)
        self.options = dict(options or {})
        self.keypoint_noise_px = check_keypoint_noise(keypoint_noise_px)
        if ref is not None:
            find_frame(self.seq, str(ref)), find_frame(self.seq, str(query))
        # the GUI's defaults must make a method (options, model, features) before anything is served
        build_method(method, features, self.options, self.model_path, keypoint_noise_px=self.keypoint_noise_px)
        self.bind = check_bind(host, port)  # the bound addresses; the port is filled in below

        self._lock = threading.RLock()
        self._closed = threading.Event()
        self.nodes: dict[str, Any] = {}
        self.gui: dict[str, Any] = {}
        self.ref = self.query = None
        self.T_gt: np.ndarray | None = None
        self.timeline = Timeline([])
        self.worker: SolveWorker | None = None
        self.result = None
        self.drag_pose: np.ndarray | None = None  # [4, 4] T_ref_query of the gizmo once dragged
        self._seen = 0
        self._playing = False

        self.server = _LocalViserServer(host=host, port=port, label="nerfels", verbose=False)
        try:
            if port and self.server.get_port() != port:  # taken between check_bind and viser's bind
                raise ConfigError(f"port {port} on {host!r} was taken before the server could bind it; "
                                  "pick another port, or port 0 for a free one")
            self.server.gui.configure_theme(show_share_button=False)
            self.server.scene.set_up_direction("-y")  # OpenCV: y points down
            self._build_gui(methods, feats, method, features)
            if ref is None and self.pairs:
                ref, query = self.pairs[0].ref, self.pairs[0].query
            if ref is not None:
                self.set_pair(ref, query)
            if history is not None:
                self.load_history(history)
            self._threads = [threading.Thread(target=self._poll_loop, name="nerfels-view-poll", daemon=True),
                             threading.Thread(target=self._play_loop, name="nerfels-view-play", daemon=True)]
            for t in self._threads:
                t.start()
        except BaseException:
            self.server.stop()
            raise

    # -- public -----------------------------------------------------------------------

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        """``http://HOST:PORT`` that opens the app on this machine (127.0.0.1 for a wildcard host)."""
        host = {"": "127.0.0.1", "0.0.0.0": "127.0.0.1", "::": "::1"}.get(self.server.get_host(),
                                                                         self.server.get_host())
        return f"http://{_address_text(host, self.port)}"

    @property
    def bind_text(self) -> str:
        """The bound addresses with the port: ``127.0.0.1:8080``, ``0.0.0.0:8080, [::]:8080``."""
        return ", ".join(_address_text(a, self.port) for a in self.bind)

    @property
    def exposure_warning(self) -> str | None:
        """None when the app listens on loopback only, else what that exposes (``exposure_warning``)."""
        return exposure_warning(self.bind, self.port)

    def wait(self) -> None:
        """Serve until Ctrl-C (KeyboardInterrupt), then close."""
        try:
            while not self._closed.is_set():
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass
        finally:
            self.close()

    def close(self) -> None:
        """Stop a running solve (at its next event), the app's threads and the server."""
        if self._closed.is_set():
            return
        self._closed.set()
        w = self.worker
        if w is not None and w.running:
            w.stop()
            w.join(timeout=5.0)  # a solve between events (a long step) ends in its daemon thread
        for t in getattr(self, "_threads", ()):
            t.join(timeout=2.0)
        self.server.stop()

    def __enter__(self) -> "ViewerApp":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def set_pair(self, ref: str, query: str) -> None:
        """Show pair (``ref``, ``query``): its point cloud and cameras; clears the timeline."""
        from nerfels.cli.solve import find_frame

        ref_f, query_f = find_frame(self.seq, str(ref)), find_frame(self.seq, str(query))
        with self._lock:
            if self.worker is not None and self.worker.running:
                raise SolveBusy("a solve is running; change the pair when it has finished")
            self.ref, self.query = ref_f, query_f
            self.T_gt = None
            if ref_f.T_world_cam is not None and query_f.T_world_cam is not None:
                T = relative_pose(ref_f.T_world_cam, query_f.T_world_cam)
                self.T_gt = T if np.isfinite(T).all() else None
            self.gui["ref"].value, self.gui["query"].value = ref_f.name, query_f.name
            self._build_scene()
            self._set_timeline(Timeline([], self.T_gt))

    def load_history(self, history: str | Path | Recorder, ref: str | None = None, query: str | None = None) -> None:
        """Show a recorded solve (a ``Recorder`` or its ``.npz``) without solving; with
        ``ref``/``query`` it is the pair's history (else the current pair's)."""
        if not isinstance(history, Recorder):
            history = Recorder.load(history)
        if ref is not None:
            self.set_pair(ref, query)
        if self.ref is None:
            raise ConfigError("load_history: no pair is shown; pass ref and query")
        with self._lock:
            self.worker = None
            self._set_timeline(Timeline(history.events, self.T_gt))
            self._place_gizmo()
            self._status(f"history: {len(self.timeline)} steps of {self.ref.name} -> {self.query.name}")
            if len(self.timeline):
                self.show_step(len(self.timeline) - 1)

    def run(self, ref: str | None = None, query: str | None = None, method: str | None = None,
            features: str | None = None, options: dict | None = None,
            T_query_ref_init: np.ndarray | None = None, keypoint_noise_px: float | None = None) -> SolveWorker:
        """Start solving a pair in the worker thread (defaults: the GUI's values); returns the worker.

        ``T_query_ref_init`` ``[4, 4]`` starts a refining method there instead of at PnP.
        """
        with self._lock:
            if self.worker is not None and self.worker.running:
                raise SolveBusy(f"a solve is already running ({self.ref.name} -> {self.query.name}); "
                                "wait for it to finish")
            ref = ref or self.gui["ref"].value
            query = query or self.gui["query"].value
            if self.ref is None or ref != self.ref.name or query != self.query.name:
                self.set_pair(ref, query)
            method = method or self.gui["method"].value
            features = features or self.gui["features"].value
            opts = dict(self.options if options is None else options)
            noise = check_keypoint_noise(self.gui["noise"].value if keypoint_noise_px is None else keypoint_noise_px)
            m = build_method(method, features, opts, self.model_path, T_query_ref_init, keypoint_noise_px=noise)
            if self.radius is None and getattr(m, "model", None) is not None:
                self.radius = float(m.model.radius)
            self.result = None
            self._seen = -1
            self._set_timeline(Timeline([], self.T_gt))
            self.worker = SolveWorker(m, self.ref, self.query, threads=self.threads).start()
            start = "the dragged pose" if T_query_ref_init is not None else "PnP"
            self._status(f"solving {self.ref.name} -> {self.query.name} with {method} ({features}) from {start} ...")
            return self.worker

    def show_step(self, k: int) -> None:
        """Move the step slider (and with it the scene and images) to global step ``k``."""
        slider = self.gui["step"]
        if slider.value == int(k):  # assigning the same value fires no callback
            self._set_step(int(k))
        else:
            slider.value = int(k)

    # -- GUI --------------------------------------------------------------------------

    def _build_gui(self, methods: list[str], feats: list[str], method: str, features: str) -> None:
        gui, g = self.server.gui, self.gui
        with gui.add_folder("Pair"):
            if self.pairs:
                labels = [f"{p.ref} -> {p.query} ({100 * p.overlap:.0f}%)" for p in self.pairs]
                g["pair"] = gui.add_dropdown("Pair", labels, initial_value=labels[0])

                @g["pair"].on_update
                def _(event) -> None:
                    def show() -> None:
                        p = self.pairs[labels.index(g["pair"].value)]
                        self.set_pair(p.ref, p.query)

                    self._guarded(show, event)

            g["ref"] = gui.add_text("Reference", initial_value="")
            g["query"] = gui.add_text("Query", initial_value="")
            g["show_pair"] = gui.add_button("Show pair")
            g["method"] = gui.add_dropdown("Method", methods, initial_value=method)
            g["features"] = gui.add_dropdown("Features", feats, initial_value=features)
            g["noise"] = gui.add_number("Keypoint noise (px)", initial_value=self.keypoint_noise_px, min=0.0,
                                        step=0.5, hint="std of the noise on query keypoints (gt features only)")
            g["options"] = gui.add_text("Options", initial_value=", ".join(f"{k}={v}" for k, v in self.options.items()),
                                        hint="method options KEY=VALUE, comma separated (e.g. iters=100)")
            g["from_gizmo"] = gui.add_checkbox("Start from gizmo", initial_value=False,
                                               hint="start the refinement at the dragged gizmo pose instead of PnP")
            g["reset_gizmo"] = gui.add_button("Reset gizmo")
            g["run"] = gui.add_button("Run", icon=viser.Icon.PLAYER_PLAY)
            g["status"] = gui.add_markdown("pick a pair and press **Run**")
        with gui.add_folder("Steps"):
            g["step"] = gui.add_slider("Step", min=0, max=0, step=1, initial_value=0)
            g["play"] = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            g["fps"] = gui.add_slider("Steps per second", min=1, max=60, step=1, initial_value=15)
            g["follow"] = gui.add_checkbox("Follow the solve", initial_value=True)
            g["step_label"] = gui.add_markdown("no steps yet")
        # strips, plots and codes in a second panel docked left, beside the 3D view
        panel = gui.add_panel()
        self._strip_folder = panel.add_tab("Nerfels", viser.Icon.PHOTO)
        self._plot_folder = panel.add_tab("Plots", viser.Icon.CHART_LINE)
        self._codes_folder = panel.add_tab("Codes", viser.Icon.CHART_DOTS)
        with self._strip_folder:
            g["strip_legend"] = gui.add_markdown("per Nerfel / patch: observed | rendered | planar | residual "
                                                 f"(residual: blue -{RESIDUAL_RANGE} .. red +{RESIDUAL_RANGE})",
                                                 order=0)
        with self._codes_folder:
            g["tsne_note"] = gui.add_markdown("no t-SNE (needs MODEL.tsne.npy beside --model)"
                                              if self.tsne is None else "")
        panel.dock_left()
        panel.set_width(360)
        self._panel = panel

        g["step"].on_update(lambda e: self._guarded(lambda: self._set_step(int(g["step"].value)), e))
        g["show_pair"].on_click(lambda e: self._guarded(lambda: self.set_pair(g["ref"].value, g["query"].value), e))
        g["run"].on_click(lambda e: self._guarded(self._run_clicked, e))
        g["reset_gizmo"].on_click(lambda e: self._guarded(self._reset_gizmo, e))

        @g["play"].on_click
        def _(_event) -> None:
            self._playing = not self._playing
            g["play"].label = "Pause" if self._playing else "Play"
            g["play"].icon = viser.Icon.PLAYER_PAUSE if self._playing else viser.Icon.PLAYER_PLAY
            if self._playing and g["step"].value >= len(self.timeline) - 1:
                g["step"].value = 0  # play again from the start

    def _guarded(self, fn, event=None) -> None:
        """Run a GUI callback; an error becomes the status line instead of a dead callback,
        except ``SolveBusy``: a notification to the client of ``event`` only (the status line
        keeps showing the running solve to every client)."""
        try:
            fn()
        except SolveBusy as exc:
            client = getattr(event, "client", None)
            if client is None:
                self._status(f"**busy:** {exc}")
            else:
                client.add_notification("nerfels: busy", str(exc), color="yellow", auto_close_seconds=10.0)
        except (ConfigError, DatasetError, KeyError, ValueError) as exc:
            self._status(f"**error:** {exc}")

    def gizmo_pose(self) -> np.ndarray:
        """``[4, 4]`` ``T_query_ref`` of the gizmo's current pose (the pose a run "from gizmo" starts at)."""
        h = self.nodes["/world/query_drag"]
        return invert_pose(viser_to_pose(h.wxyz, h.position))

    def _run_clicked(self) -> None:
        init = self.gizmo_pose() if self.gui["from_gizmo"].value else None
        self.run(options=parse_options(self.gui["options"].value), T_query_ref_init=init)

    def _status(self, text: str) -> None:
        self.gui["status"].content = text

    # -- scene ------------------------------------------------------------------------

    def _frustum(self, name: str, frame, T_ref_cam: np.ndarray | None, colour, image: bool, scale: float):
        fy = float(frame.K[1, 1])
        wxyz, pos = pose_to_viser(np.eye(4) if T_ref_cam is None else T_ref_cam)
        h = self.server.scene.add_camera_frustum(
            name, fov=2 * np.arctan2(frame.height / 2, fy), aspect=frame.width / frame.height, scale=scale,
            color=colour, image=_small(frame.rgb) if image else None, wxyz=wxyz, position=pos,
            visible=T_ref_cam is not None, thickness=2.0, thickness_units="screen")
        self.nodes[name] = h
        return h

    def _build_scene(self) -> None:
        """(Re)build the pair's static nodes; the step-dependent ones start hidden."""
        scene, ref, query = self.server.scene, self.ref, self.query
        pts, cols = depth_points(ref, MAX_POINTS)
        depth = float(np.median(pts[:, 2])) if len(pts) else 1.0
        self._scale = s = 0.12 * depth
        if self.radius is None:
            self._default_radius = 0.05 * depth  # no model: a size that reads at this scene's scale
        for name in [n for n in self.nodes if n.startswith("/world/nerfels/")]:
            self.nodes.pop(name).remove()
        with self.server.atomic():
            self.nodes["/world/points"] = scene.add_point_cloud("/world/points", pts.astype(np.float32), cols,
                                                                point_size=self._point_size(len(pts), depth),
                                                                point_shape="square", point_shading="flat")
            self._frustum("/world/ref", ref, np.eye(4), COLOURS["ref"], True, s)
            self._frustum("/world/query_gt", query, None if self.T_gt is None else invert_pose(self.T_gt),
                          COLOURS["query_gt"], True, s)
            self._frustum("/world/query_init", query, None, COLOURS["query_init"], False, s)
            self._frustum("/world/query_est", query, None, COLOURS["query_est"], True, s)
            self.nodes["/world/query_drag"] = g = scene.add_transform_controls("/world/query_drag", scale=0.8 * s,
                                                                              depth_test=False)
            self._frustum("/world/query_drag/camera", query, np.eye(4), COLOURS["drag"], False, 0.8 * s)
            self.nodes["/world/hypotheses"] = scene.add_point_cloud(
                "/world/hypotheses", np.zeros((1, 3), np.float32), COLOURS["nerfel"], point_size=0.01 * depth,
                point_shape="circle", visible=False)
            self.server.initial_camera.position = (0.0, -0.35 * depth, -0.5 * depth)
            self.server.initial_camera.look_at = (0.0, 0.0, depth)
            self.server.initial_camera.up = (0.0, -1.0, 0.0)

        @g.on_update
        def _(event) -> None:
            if event.phase == "end":
                self.drag_pose = viser_to_pose(g.wxyz, g.position)
                self.gui["from_gizmo"].value = True
                if self.T_gt is not None:
                    t, r = pose_errors_np(invert_pose(self.drag_pose), self.T_gt)
                    self._status(f"gizmo pose: {100 * t:.1f} cm, {r:.2f} deg from the ground truth; "
                                 "press **Run** to start there")

        self._place_gizmo()

    def _point_size(self, n: int, depth: float) -> float:
        """World-unit point size that about tiles the reference view: the pixel footprint
        at the median depth times the subsampling stride."""
        ref = self.ref
        stride = np.sqrt(ref.width * ref.height / max(1, n))
        return float(1.2 * stride * depth / ref.K[0, 0])

    def _place_gizmo(self) -> None:
        """Put the gizmo at the run's initial pose, else at the ground truth (drag from there)."""
        T = self.timeline.T_query_ref_init
        T = T if T is not None else self.T_gt
        h = self.nodes.get("/world/query_drag")
        if h is None:
            return
        h.visible = T is not None
        if T is not None:
            h.wxyz, h.position = pose_to_viser(invert_pose(T))
        self.drag_pose = None

    def _reset_gizmo(self) -> None:
        self._place_gizmo()
        self.gui["from_gizmo"].value = False

    def _nerfel_node(self, i: int):
        name = f"/world/nerfels/{i}"
        if name not in self.nodes:
            r = self.radius if self.radius is not None else self._default_radius
            self.nodes[name] = self.server.scene.add_icosphere(name, radius=r, color=COLOURS["nerfel"],
                                                               subdivisions=2, wireframe=True)
        return self.nodes[name]

    # -- timeline and steps -----------------------------------------------------------

    def _set_timeline(self, timeline: Timeline) -> None:
        """Show a (new or grown) timeline: slider range, plots, strips, codes."""
        with self._lock:
            self.timeline = timeline
            n = len(timeline)
            slider = self.gui["step"]
            if slider.value > max(0, n - 1):
                slider.value = max(0, n - 1)
            slider.max = max(0, n - 1)
            slider.disabled = n == 0
            self._update_plots()
            self._update_codes()
            if n == 0:
                self._hide_step_nodes()
                self.gui["step_label"].content = "no steps yet"

    def _hide_step_nodes(self) -> None:
        with self.server.atomic():
            for name in ("/world/query_est", "/world/query_init", "/world/hypotheses"):
                if name in self.nodes:
                    self.nodes[name].visible = False
            for name, h in self.nodes.items():
                if name.startswith("/world/nerfels/"):
                    h.visible = False
            for name, h in self.gui.items():
                if name.startswith("strip/"):
                    h.visible = False

    def _set_step(self, k: int) -> None:
        """Update the scene and images to global step ``k`` (one atomic batch)."""
        with self._lock:
            tl = self.timeline
            if not 0 <= k < len(tl):
                return
            with self.server.atomic():
                T = tl.pose_at(k)
                est = self.nodes["/world/query_est"]
                if T is not None and np.isfinite(T).all():
                    est.wxyz, est.position = pose_to_viser(invert_pose(T))
                    est.visible = True
                else:
                    est.visible = False
                init = self.nodes["/world/query_init"]
                if tl.T_query_ref_init is not None:
                    init.wxyz, init.position = pose_to_viser(invert_pose(tl.T_query_ref_init))
                    init.visible = True
                poses = tl.nerfel_poses_at(k)
                for i, Tn in poses.items():
                    h = self._nerfel_node(i)
                    h.wxyz, h.position = pose_to_viser(Tn)
                    h.visible = True
                for name, h in self.nodes.items():
                    if name.startswith("/world/nerfels/") and int(name.rsplit("/", 1)[1]) not in poses:
                        h.visible = False
                hyp = tl.hypotheses_at(k)
                hn = self.nodes["/world/hypotheses"]
                if hyp is not None:
                    hn.points = hyp.astype(np.float32)
                    hn.colors = np.tile(np.array(COLOURS["nerfel"], np.uint8), (len(hyp), 1))
                    hn.visible = True
                else:
                    hn.visible = False
                self._update_strips(k)
                self.gui["step_label"].content = tl.label(k)

    def _update_strips(self, k: int) -> None:
        tl = self.timeline
        views = tl.patches_at(k)
        T = tl.pose_at(k)
        nerfel_poses = {i: Tf for i, (_, Tf) in tl.nerfel_final.items()}
        with self._strip_folder:
            for name, view in sorted(views.items()):
                planar = mask = None
                if view.stage == REFINE and name in nerfel_poses and T is not None:
                    # the planar-patch prediction through the Nerfel's centre at this pose
                    z = float(nerfel_poses[name][2, 3])
                    if z > 0:
                        planar, mask = planar_at_pixels(self.ref.rgb, self.ref.K, self.query.K, T, z, view.uv)
                img = strip_image(view, planar, mask)
                what = "observed | rendered | planar | residual" if planar is not None else \
                    "observed | rendered | residual"
                label = f"{'Nerfel' if nerfel_poses else 'patch'} {name} ({view.stage}): {what}"
                key = f"strip/{name}"
                h = self.gui.get(key)
                if h is None:
                    self.gui[key] = self.server.gui.add_image(img, label=label, format="png", order=float(name) + 10)
                else:
                    h.image, h.label, h.visible = img, label, True
            for key, h in self.gui.items():
                if key.startswith("strip/") and int(key.split("/")[1]) not in views:
                    h.visible = False

    def _uplot(self, key: str, title: str, data: tuple, labels: list[str], log: bool) -> None:
        """Create or update uPlot ``key`` (one x array, one series per label)."""
        palette = ["#e4572e", "#17bebb", "#ffc914", "#76b041", "#2e86ab", "#a23b72", "#f18f01", "#6c757d"]
        h = self.gui.get(key)
        if h is not None and len(h.series) == len(data):
            h.data = data
            h.visible = True
            return
        if h is not None:
            h.remove()
        series = (viser.uplot.Series(label="step"),) + tuple(
            viser.uplot.Series(label=lab, stroke=palette[j % len(palette)], width=2) for j, lab in enumerate(labels))
        scales = {"x": {"time": False, "auto": True}, "y": {"distr": 3 if log else 1}}
        with self._plot_folder:
            self.gui[key] = self.server.gui.add_uplot(data, series, title=title, scales=scales, aspect=1.6)

    def _update_plots(self) -> None:
        tl = self.timeline
        x, total = tl.series(REFINE, "total")
        if len(x) >= 2:
            terms = [t for t in ("total", "reprojection", "photometric") if t in tl.steps[-1].event.losses
                     or any(s.stage == REFINE and t in s.event.losses for s in tl.steps)]
            ys = [tl.series(REFINE, t)[1] for t in terms]
            ys = [np.where(y > 0, y, np.nan) for y in ys]  # a log axis has no 0
            self._uplot("loss", "refine loss (log)", (x, *ys), terms, log=True)
            err = tl.pose_errors(REFINE)
            if err is not None:
                xe, t, r = err
                self._uplot("pose_error", "query error: cm, deg", (xe, 100 * t, r), ["t_err cm", "r_err deg"],
                            log=False)
        inv = [i for i in sorted({s.nerfel for s in tl.steps if s.stage == INVERSION and s.nerfel is not None})]
        series = [tl.series(INVERSION, "total", i) for i in inv]
        series = [(xi, yi) for xi, yi in series if len(xi) >= 2]
        if series:
            n = min(len(xi) for xi, _ in series)  # the Nerfels' inversions share their iterations
            self._uplot("inversion_loss", "inversion loss per Nerfel (log)",
                        (series[0][0][:n], *[np.where(yi[:n] > 0, yi[:n], np.nan) for _, yi in series]),
                        [f"Nerfel {i}" for i in inv[:len(series)]], log=True)
        for key in ("loss", "pose_error", "inversion_loss"):
            if key in self.gui and len(tl) == 0:
                self.gui[key].visible = False

    def _update_codes(self) -> None:
        if self.tsne is None:
            return
        img = tsne_image(self.tsne, {i: c for i, c in self.timeline.nearest_code.items() if 0 <= c < len(self.tsne)})
        h = self.gui.get("tsne")
        if h is None:
            with self._codes_folder:
                self.gui["tsne"] = self.server.gui.add_image(img, label="code t-SNE", format="png")
        else:
            h.image = img

    def _load_model(self, path: Path) -> None:
        from nerfels.train import load_model
        from nerfels.train.tsne import read_tsne

        model = load_model(path)
        self.radius = float(model.radius)
        self.tsne = read_tsne(path, len(model.codes))

    # -- background threads -----------------------------------------------------------

    def _poll_loop(self) -> None:
        """Turn a running solve's new events into the timeline, every 0.25 s."""
        last_plot = 0.0
        while not self._closed.wait(0.25):
            w = self.worker
            if w is None:
                continue
            try:
                n = len(w.recorder)
                done = not w.running
                if n == self._seen and not done:
                    continue
                if done and self._seen == -2:  # finished and shown
                    continue
                with self._lock:
                    if w is not self.worker:
                        continue
                    tl = Timeline(w.events(), self.T_gt)
                    self.timeline = tl
                    slider = self.gui["step"]
                    slider.max = max(0, len(tl) - 1)
                    slider.disabled = len(tl) == 0
                    if time.monotonic() - last_plot > 1.0 or done:
                        self._update_plots()
                        last_plot = time.monotonic()
                    if len(tl) and self.gui["follow"].value:
                        self.show_step(len(tl) - 1)
                    self._seen = n
                    if done:
                        self._finish(w)
                        self._seen = -2
            except Exception as exc:  # never let the poll thread die silently
                self._status(f"**error while updating:** {type(exc).__name__}: {exc}")

    def _finish(self, w: SolveWorker) -> None:
        self.result = w.result
        self._update_codes()
        self._place_gizmo()
        if w.error is not None:
            self._status(f"**solve failed:** `{w.error.strip().splitlines()[-1]}`")
            return
        r = w.result
        line = f"**{r.status}** after {w.seconds:.1f} s" + (f" ({r.reason})" if r.reason else "")
        for label, T in (("initial", r.T_query_ref_init), ("final", r.T_query_ref)):
            if T is not None and self.T_gt is not None:
                t, rot = pose_errors_np(T, self.T_gt)
                line += f"; {label} {100 * t:.2f} cm, {rot:.3f} deg"
        self._status(line)

    def _play_loop(self) -> None:
        while not self._closed.is_set():
            fps = max(1, int(self.gui["fps"].value))
            if self._closed.wait(1.0 / fps):
                break
            if not self._playing:
                continue
            n = len(self.timeline)
            k = self.gui["step"].value
            if n == 0 or k >= n - 1:
                self._playing = False
                self.gui["play"].label = "Play"
                self.gui["play"].icon = viser.Icon.PLAYER_PLAY
                continue
            self.gui["step"].value = k + 1


__all__ = ["ViewerApp", "SolveBusy", "SCENE_NODES", "check_bind", "check_keypoint_noise", "is_loopback",
           "exposure_warning", "parse_options", "pose_to_viser", "viser_to_pose", "strip_image", "tsne_image"]
