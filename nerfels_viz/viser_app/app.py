"""The viser browser app: pick a pair, run a method, step through its solve.

``ViewerApp`` serves one page (``app.url``).  It checks its arguments, binds the
server and composes the three parts of the app, each in its own module:

- ``scene.Scene``: the 3D scene in the reference camera frame (``SCENE_NODES``;
  ``app.nodes`` maps each name to its viser handle);
- ``panels``: the GUI, one module per panel (``app.gui`` maps names to handles):
  pair / method / run controls, the step slider with Play, the per-Nerfel strips, the
  loss and pose-error plots, the code t-SNE;
- ``controller.Controller`` (``ViewerApp``'s base): the shown pair, the timeline
  (``state.Timeline``) and the selected step, and the solve in a ``worker.SolveWorker``
  thread (``nerfels.pipeline``: the pair, the method built once per run), one at a time
  for all clients.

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
import logging
import socket
import time
from pathlib import Path

import numpy as np
import viser

from nerfels.errors import ConfigError
from nerfels.methods import MethodContext
from nerfels.numerics import set_threads
from nerfels.pipeline import MethodSpec, build_method
from nerfels.solve.events import Recorder
from nerfels_viz.viser_app.controller import Controller, SolveBusy, check_keypoint_noise, parse_options
from nerfels_viz.viser_app.panels.codes import tsne_image
from nerfels_viz.viser_app.panels.strips import strip_image
from nerfels_viz.viser_app.scene import SCENE_NODES, pose_to_viser, viser_to_pose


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


class OneLineWebsocketErrors(logging.Filter):
    """Makes the websocket server's "connection handler failed" record (a client sent a
    frame viser cannot decode: not msgpack, no or an unknown message type, missing
    fields) one line naming the client and the error, instead of viser's traceback; the
    connection is dropped as before and every other client is served."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.exc_info and record.getMessage() in ("connection handler failed", "opening handshake failed"):
            exc = record.exc_info[1]
            ws = getattr(record, "websocket", None)
            peer = getattr(ws, "remote_address", None)
            who = f" from {_address_text(str(peer[0]), int(peer[1]))}" if peer else ""
            what = "a bad message" if record.getMessage().startswith("connection") else "a bad handshake"
            record.msg = (f"nerfels view: dropped a websocket connection{who} after {what}: "
                          f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}".rstrip(": "))
            record.args = ()
            record.exc_info = record.exc_text = None
        elif record.exc_info and "_handle_incoming_message" in record.getMessage():
            # asyncio's "Task exception was never retrieved" of viser's handler of one
            # message: a value viser cannot cast (a number field sent infinity or NaN
            # over the websocket); the message is not applied, the connection stays
            exc = record.exc_info[1]
            record.msg = (f"nerfels view: ignored a websocket message viser could not apply: "
                          f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}".rstrip(": "))
            record.args = ()
            record.exc_info = record.exc_text = None
        return True


def quiet_websocket_errors() -> None:
    """Install ``OneLineWebsocketErrors`` on the websocket server's logger and on asyncio's
    (where a failed message handler is reported), once each."""
    for name in ("websockets.server", "asyncio"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, OneLineWebsocketErrors) for f in logger.filters):
            logger.addFilter(OneLineWebsocketErrors())


def refuse_fractions_in_whole_number_fields(server: viser.ViserServer, report) -> None:
    """viser casts the number a client sends to its field's type before applying it, so
    ``int(2.5)`` made a whole-number field ("Sizes per axis", "Starts per cell") 2 without
    a word.  This wraps viser's handler of a client's GUI updates: a value with a fraction
    sent to a field that holds an int is not applied, ``report(text)`` says so (the status
    line) and the clients are sent the field's value again; every other message goes on to
    viser unchanged (infinity and NaN are refused by viser's own cast,
    ``OneLineWebsocketErrors``)."""
    import math

    from viser import _messages

    gui = server.gui
    handler = gui._handle_gui_updates

    async def checked(client_id, message) -> None:
        handle = gui._gui_input_handle_from_uuid.get(message.uuid)
        value = message.updates.get("value") if isinstance(message.updates, dict) else None
        if (handle is not None and type(handle._impl.value) is int and isinstance(value, float)
                and math.isfinite(value) and not value.is_integer()):
            kept, label = handle._impl.value, getattr(handle._impl.props, "label", "a number field")
            report(f"**error:** {label}: {value:g} is not a whole number; kept {kept}")
            gui._websock_interface.queue_message(_messages.GuiUpdateMessage(message.uuid, {"value": kept}))
            return
        await handler(client_id, message)

    gui._websock_interface.unregister_handler(_messages.GuiUpdateMessage, handler)
    gui._websock_interface.register_handler(_messages.GuiUpdateMessage, checked)


class _LocalViserServer(viser.ViserServer):
    """A ``ViserServer`` that refuses share-URL requests: any client may send one, and the
    tunnel it opens would put this unauthenticated app on a public URL."""

    def request_share_url(self, verbose: bool = True) -> None:
        return None


def _available_methods() -> list[str]:
    from nerfels.methods import available_methods

    return available_methods()


def _available_features() -> list[str]:
    from nerfels.features import PRESETS

    return list(PRESETS)




def _load_model(path: Path) -> tuple[float, np.ndarray | None]:
    """(Nerfel radius, ``[N, 2]`` code t-SNE or None) of a trained model file."""
    from nerfels.train import load_model
    from nerfels.train.tsne import read_tsne

    model = load_model(path)
    return float(model.radius), read_tsne(path, len(model.codes))


class ViewerApp(Controller):
    """The viser app (module docstring): checks, binds, composes, serves.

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
        start: where a refining method starts, ``"pnp"`` or ``"gt"`` (``MethodContext.start``).
        truth: a ``truth.json`` of ``nerfels truth``: the pair panel's truth line reads a pair's
            verdict there (``panels.truth``); pairs it lacks are checked on demand.

    Every argument is checked before the server starts (ConfigError or DatasetError,
    nothing served): the default method is built once with the options, the model and
    the features, and every frame named (``ref``, ``query``, the pairs CSV) is looked up.
    """

    def __init__(self, dataset: str | Path, model: str | Path | None = None, pairs_csv: str | Path | None = None,
                 history: str | Path | Recorder | None = None, ref: str | None = None, query: str | None = None,
                 method: str = "nerfels", features: str = "sift", options: dict | None = None,
                 host: str = "127.0.0.1", port: int = 8080, threads: int = 1, keypoint_noise_px: float = 0.0,
                 start: str = "pnp", truth: str | Path | None = None):
        from nerfels.data.readers import open_sequence
        from nerfels_viz.viser_app.panels.truth import read_truth_file

        seq = open_sequence(dataset)
        model_path = Path(model) if model is not None else None
        radius, tsne = _load_model(model_path) if model_path is not None else (None, None)
        pairs = []
        if pairs_csv is not None:
            from nerfels.data.pairs import read_pairs_csv

            pairs = read_pairs_csv(pairs_csv)
            scenes = sorted({p.scene for p in pairs if p.scene is not None})
            if scenes:  # as eval refuses it: the viewer shows one sequence, whose frames have no scene
                raise ConfigError(f"{pairs_csv}: the pairs name scenes of a collection ({', '.join(scenes[:3])}"
                                  f"{', ...' if len(scenes) > 3 else ''}) but {dataset} is one sequence: view one "
                                  f"scene's folder with pairs made by `nerfels pairs` on it")
            for p in pairs:
                try:
                    seq.find_frame(p.ref), seq.find_frame(p.query)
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
        # The viewer's start, in the main thread: torch's thread count is process-wide, so
        # it is set once here, and each solve's worker thread picks it up (shared cores:
        # one thread is faster, as for nerfels solve --threads).
        set_threads(threads)
        self.truth_file = None if truth is None else str(truth)
        self.truth_records = None if truth is None else read_truth_file(truth)
        if ref is not None:
            seq.find_frame(str(ref)), seq.find_frame(str(query))
        defaults = MethodSpec(method, MethodContext(features=features, model_path=model_path,
                                                    options=dict(options or {}), start=start,
                                                    keypoint_noise_px=check_keypoint_noise(keypoint_noise_px)))
        # the GUI's defaults must make a method (options, model, features) before anything is served
        build_method(defaults)
        self.bind = check_bind(host, port)  # the bound addresses; the port is filled in below
        quiet_websocket_errors()

        server = _LocalViserServer(host=host, port=port, label="nerfels", verbose=False)
        try:
            if port and server.get_port() != port:  # taken between check_bind and viser's bind
                raise ConfigError(f"port {port} on {host!r} was taken before the server could bind it; "
                                  "pick another port, or port 0 for a free one")
            server.gui.configure_theme(show_share_button=False)
            super().__init__(server, seq, defaults, methods, feats, pairs=pairs, radius=radius, tsne=tsne)
            refuse_fractions_in_whole_number_fields(server, self._status)
            if ref is None and self.pairs:
                ref, query = self.pairs[0].ref, self.pairs[0].query
            if ref is not None:
                self.set_pair(ref, query)
            if history is not None:
                self.load_history(history)
            self.start()
        except BaseException:
            server.stop()
            raise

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
        """Serve until Ctrl-C (KeyboardInterrupt; SIGTERM and SIGHUP raise one in the CLI),
        then close; ``interrupted_by`` is then the signal's number."""
        self.interrupted_by: int | None = None
        try:
            while not self._closed.is_set():
                time.sleep(0.1)
        except KeyboardInterrupt as exc:
            import signal

            self.interrupted_by = int(getattr(exc, "signum", signal.SIGINT))
        finally:
            self.close()

    def close(self) -> None:
        """Stop a running solve (at its next event), the app's threads and the server."""
        if self._closed.is_set():
            return
        self.stop()
        self.server.stop()

    def __enter__(self) -> "ViewerApp":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["ViewerApp", "SolveBusy", "SCENE_NODES", "check_bind", "check_keypoint_noise", "is_loopback",
           "exposure_warning", "parse_options", "pose_to_viser", "viser_to_pose", "strip_image", "tsne_image"]
