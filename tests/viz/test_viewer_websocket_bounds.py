"""Sizes a websocket client sends past what the form allows (issue 24's probe, tried again
over the websocket in session 8): Iterations 1e8 and a basin grid past the form's cap
of 9 (100000, 26, infinity, NaN, a fraction) start nothing and say why on the status
line; a grid the form does not offer but the bound admits (the form caps at 9, the
bound is 25) is mapped and stopped by Stop within its start."""

from __future__ import annotations

import gc
import logging
import time
from pathlib import Path

import pytest

from nerfels_viz.viser_app import ViewerApp
from nerfels_viz.viser_app.panels.basin import BasinPanel
from tests.viz.helpers import tiny_sequence
from tests.viz.test_viewer_misuse import Client, _registered, _status_uuid, _wait, reset_status

W, H = 96, 72
TIMEOUT = 60.0


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory) -> Path:
    return tiny_sequence(tmp_path_factory, "viewer-ws-bounds", 3, W, H)


@pytest.fixture(scope="module")
def app(seq_path):
    a = ViewerApp(seq_path, ref="0", query="1", method="planar", features="gt", options={"preset": "paper"}, port=0)
    yield a
    a.close()


def _basin(app) -> BasinPanel:
    return next(p for p in app.panels if isinstance(p, BasinPanel))


def _idle(app) -> bool:
    return (app.worker is None or (not app.worker.running and app._seen == -2)) and not _basin(app).running.is_set()


def test_iterations_past_the_bound_over_the_websocket_start_nothing(app):
    assert _wait(lambda: _idle(app), TIMEOUT)
    c = Client(app.port)
    try:
        assert c.synced() and _registered(app, 1)
        status, worker = _status_uuid(app), app.worker
        for value in ("100000000", "1e8", "10001"):
            c.send({"type": "GuiUpdateMessage", "uuid": c.uuid("Iterations"), "updates": {"value": value}})
            assert _wait(lambda: app.gui["iters"].value == value), value  # applied: the press comes after
            c.press(c.uuid("Run"))
            assert c.wait_for(lambda _ms: "error" in (c.markdown(status) or "") and "iters" in c.markdown(status)
                              and "10000" in c.markdown(status)), (value, c.markdown(status))
            assert app.worker is worker, value  # nothing was started
            reset_status(app, c)
    finally:
        app.gui["iters"].value = ""
        c.close()


@pytest.mark.parametrize("value", [100000, 26])
def test_a_basin_grid_past_the_bound_over_the_websocket_maps_nothing(app, value):
    assert _wait(lambda: _idle(app), TIMEOUT)
    c = Client(app.port)
    try:
        assert c.synced() and _registered(app, 1)
        c.send({"type": "GuiUpdateMessage", "uuid": c.uuid("Sizes per axis"), "updates": {"value": value}})
        assert _wait(lambda: app.gui["basin_grid"].value == value)  # viser keeps what a client sends
        reset_status(app, c)
        c.press(c.uuid("Run basin"))
        status = _status_uuid(app)
        assert c.wait_for(lambda _ms: "error" in (c.markdown(status) or "") and "grid" in c.markdown(status)
                          and "[1, 25]" in c.markdown(status)), c.markdown(status)
        assert not _basin(app).running.is_set()
    finally:
        app.gui["basin_grid"].value = 1
        c.close()


def test_a_fraction_in_a_whole_number_field_is_refused_on_the_status_line(app):
    """viser cast 2.5 to int before applying it: "Sizes per axis" silently became 2.  Now
    it is not applied, the status line says so, and the client is sent the kept value; a
    whole number sent as a float (4.0) is applied."""
    assert _wait(lambda: _idle(app), TIMEOUT)
    app.gui["basin_grid"].value = 3
    c = Client(app.port)
    try:
        assert c.synced() and _registered(app, 1)
        grid, status = c.uuid("Sizes per axis"), _status_uuid(app)
        app._status("reset")
        sent = len(c.snapshot())
        c.send({"type": "GuiUpdateMessage", "uuid": grid, "updates": {"value": 2.5}})
        assert c.wait_for(lambda _ms: c.markdown(status) == "**error:** Sizes per axis: 2.5 is not a whole number; "
                                                            "kept 3"), c.markdown(status)
        assert app.gui["basin_grid"].value == 3 and type(app.gui["basin_grid"].value) is int
        assert c.wait_for(lambda ms: any(m["type"] == "GuiUpdateMessage" and m.get("uuid") == grid
                                         and m["updates"].get("value") == 3 for m in ms[sent:]))
        c.send({"type": "GuiUpdateMessage", "uuid": grid, "updates": {"value": 4.0}})
        assert _wait(lambda: app.gui["basin_grid"].value == 4)
        assert type(app.gui["basin_grid"].value) is int and not c.closed.is_set()
    finally:
        app.gui["basin_grid"].value = 1
        c.close()


@pytest.mark.parametrize("value", [float("inf"), float("nan")])
def test_a_number_viser_cannot_cast_is_one_log_line_and_not_applied(app, caplog, value):
    """viser casts a number field's value to its type (an int here) before applying it:
    infinity and NaN fail there, in an asyncio task; the value is not applied, the client
    stays connected, and the log has one line, not asyncio's traceback."""
    assert _wait(lambda: _idle(app), TIMEOUT)
    caplog.set_level(logging.ERROR, logger="asyncio")
    c = Client(app.port)
    try:
        assert c.synced() and _registered(app, 1)
        before = app.gui["basin_grid"].value
        # asyncio reports a task when it is collected: whatever cyclic garbage earlier tests left
        # (a closed app's pending task: "Task was destroyed but it is pending!") is reported by the
        # collection below too, and counted as this message's; so collect it first, then count
        gc.collect()
        caplog.clear()
        c.send({"type": "GuiUpdateMessage", "uuid": c.uuid("Sizes per axis"), "updates": {"value": value}})
        # asyncio reports the failed task when it is collected (the cyclic collector, prompted)
        assert _wait(lambda: gc.collect() >= 0 and any(r.name == "asyncio" for r in caplog.records))
        assert app.gui["basin_grid"].value == before and not c.closed.is_set()
        records = [r for r in caplog.records if r.name == "asyncio"]
        assert len(records) == 1 and records[0].exc_info is None and "\n" not in records[0].getMessage()
        assert records[0].getMessage().startswith("nerfels view: ignored a websocket message viser could not apply: "
                                                  f"{'OverflowError' if value == float('inf') else 'ValueError'}: ")
    finally:
        c.close()



def test_asyncios_report_of_a_failed_message_handler_is_one_line(caplog):
    """asyncio's own "Task exception was never retrieved" report of a task running a
    coroutine named as viser's message handler, through the filter ``quiet_websocket_errors``
    installs: one line naming the error, no traceback; another task's report untouched."""
    import asyncio

    from nerfels_viz.viser_app.app import quiet_websocket_errors

    async def _handle_incoming_message():
        raise OverflowError("cannot convert float infinity to integer")

    async def other():
        raise OverflowError("not viser's")

    quiet_websocket_errors()
    caplog.set_level(logging.ERROR, logger="asyncio")
    loop = asyncio.new_event_loop()
    try:
        for coro in (_handle_incoming_message, other):
            task = loop.create_task(coro())
            loop.run_until_complete(asyncio.sleep(0))
            assert task.done()
            del task
            gc.collect()
    finally:
        loop.close()
    records = [r for r in caplog.records if r.name == "asyncio"]
    assert len(records) == 2
    assert records[0].exc_info is None and "\n" not in records[0].getMessage()
    assert records[0].getMessage() == ("nerfels view: ignored a websocket message viser could not apply: "
                                       "OverflowError: cannot convert float infinity to integer")
    assert records[1].exc_info is not None and "Task exception was never retrieved" in records[1].getMessage()

def test_a_grid_the_form_does_not_offer_is_mapped_and_stopped(app):
    """Grid 25 (form cap 9, bound 25) with 20 starts per cell: 12500 starts, far more than
    could finish here; Stop from the websocket ends the map within its start."""
    assert _wait(lambda: _idle(app), TIMEOUT)
    c = Client(app.port)
    try:
        assert c.synced() and _registered(app, 1)
        c.send({"type": "GuiUpdateMessage", "uuid": c.uuid("Sizes per axis"), "updates": {"value": 25}})
        c.send({"type": "GuiUpdateMessage", "uuid": c.uuid("Starts per cell"), "updates": {"value": 20}})
        assert _wait(lambda: (app.gui["basin_grid"].value, app.gui["basin_per_cell"].value) == (25, 20))
        c.press(c.uuid("Run basin"))
        assert _wait(lambda: _basin(app).running.is_set(), TIMEOUT)
        time.sleep(1.0)
        stops = [m["uuid"] for m in c.snapshot()
                 if m["type"] == "GuiButtonMessage" and m["props"].get("label") == "Stop"]
        t0 = time.monotonic()
        for uuid in stops:  # the controls' Stop and the basin tab's: the basin's ends the map
            c.press(uuid)
        assert _wait(lambda: not _basin(app).running.is_set(), TIMEOUT)
        stopped_s = time.monotonic() - t0
        assert stopped_s < 30.0, stopped_s  # within a start (seconds here, under load), not 12500 of them
    finally:
        app.gui["basin_grid"].value, app.gui["basin_per_cell"].value = 1, 1
        c.close()
