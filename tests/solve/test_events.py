"""Observer events: what observers receive, when, heavy fields only on request, no extra
rendering, and the Recorder's save/load round trip."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from nerfels.errors import DatasetError
from nerfels.geometry.camera import PinholeCamera
from nerfels.solve.events import Emitter, PatchImages, Recorder, StageEnd, StageStart, StepState
from nerfels.solve.joint import JointConfig, refine_pose
from nerfels.solve.patches import PlanarPatches, image_tensor, sample_bilinear


class Counting:
    """A patch model wrapper that counts renderings."""

    def __init__(self, inner):
        self.inner, self.calls = inner, 0
        self.name, self.patch_shape, self.n_patches = inner.name, inner.patch_shape, inner.n_patches

    def predict(self, T):
        self.calls += 1
        return self.inner.predict(T)

    def codes(self):
        return torch.arange(self.n_patches * 4, dtype=torch.float64).reshape(self.n_patches, 4)

    def config(self):
        return self.inner.config()


class Collect:
    def __init__(self, wants=()):
        self.wants = frozenset(wants)
        self.events = []

    def on_event(self, event):
        self.events.append(event)


@pytest.fixture()
def problem(wall_pair):
    xy, X, xq, _ = wall_pair.matches(12, 4.0, 0)
    cam = PinholeCamera.from_K(wall_pair.query.K, wall_pair.query.width, wall_pair.query.height)
    model = Counting(PlanarPatches(image_tensor(wall_pair.ref.rgb), xy[:3], X[:3, 2], cam, cam, 8))
    # start a little off the truth so that the losses move
    T0 = wall_pair.T_gt.copy()
    T0[:3, 3] += [0.02, -0.01, 0.03]
    return dict(T_init=T0, points_ref=X, xy_query=xq, camera=cam, query_image=image_tensor(wall_pair.query.rgb),
                patch_model=model)


def test_observers_receive_the_documented_states(problem):
    light, heavy = Collect(), Collect(wants={"patches", "codes"})
    config = JointConfig(iters=10, emit_every=3)
    res = refine_pose(**problem, config=config, observers=[light, heavy])
    for obs in (light, heavy):
        ev = obs.events
        assert isinstance(ev[0], StageStart) and isinstance(ev[-1], StageEnd)
        steps = ev[1:-1]
        assert all(isinstance(e, StepState) for e in steps)
        assert [e.step for e in steps] == [0, 3, 6, 9, 10]  # every 3rd and the final one
        start, end = ev[0], ev[-1]
        assert start.stage == end.stage == "refine" and start.nerfel is None
        assert start.config["joint"]["iters"] == 10 and start.config["patch_model"] == {"model": "planar", "size": 8, "plane": "fronto"}
        assert start.info == {"n_points": 12, "n_patches": 3, "patch_shape": [8, 8], "image_size": [320, 240]}
        np.testing.assert_array_equal(start.T_query_ref, problem["T_init"])
        np.testing.assert_array_equal(end.T_query_ref, res.T_query_ref)
        assert end.result["status"] == "ok" and end.result["iterations"] == 10 and end.seconds > 0
        json.dumps(start.config), json.dumps(end.result)  # JSON-ready
        for e in steps:
            assert e.T_query_ref.shape == (4, 4) and e.T_query_ref.dtype == np.float64
            assert set(e.losses) == {"reprojection", "photometric", "total"}
            np.testing.assert_allclose(e.losses["total"], e.losses["reprojection"] + 1000 * e.losses["photometric"])
            assert e.losses["total"] == res.history["total"][e.step]
            assert e.reprojection_px.shape == (12,) and e.patch_losses.shape == (3,) and e.patch_counts.shape == (3,)
            np.testing.assert_allclose(e.losses["reprojection"], (e.reprojection_px ** 2).sum())
            # the photometric term is the mean over the union of the masks
            np.testing.assert_allclose(e.losses["photometric"],
                                       (e.patch_losses * e.patch_counts).sum() / e.patch_counts.sum())
            assert e.lr == config.lr_at(min(e.step, 9))
    assert all(e.patches is None and e.codes is None for e in light.events[1:-1])
    for e in heavy.events[1:-1]:
        p = e.patches
        assert isinstance(p, PatchImages) and p.mask.shape == (3, 8, 8) and p.mask.dtype == bool
        assert p.uv.shape == (3, 8, 8, 2) and p.rendered.shape == p.observed.shape == p.residual.shape == (3, 8, 8, 3)
        np.testing.assert_array_equal(p.residual[~p.mask], 0)
        np.testing.assert_allclose(p.residual[p.mask], (p.rendered - p.observed)[p.mask])
        obs, _ = sample_bilinear(problem["query_image"], torch.from_numpy(p.uv))
        np.testing.assert_allclose(p.observed, obs.numpy(), atol=1e-12)
        np.testing.assert_array_equal(p.mask.sum((1, 2)), e.patch_counts)
        np.testing.assert_allclose(((p.residual ** 2).sum(-1).sum((1, 2)) / e.patch_counts), e.patch_losses)
        np.testing.assert_array_equal(e.codes, np.arange(12.0).reshape(3, 4))
    # poses move between steps: the events are copies, not views of the solver's tensors
    assert not np.array_equal(light.events[1].T_query_ref, light.events[-2].T_query_ref)


def test_heavy_fields_cost_no_rendering(problem):
    model = problem["patch_model"]
    config = JointConfig(iters=12)
    refine_pose(**problem, config=config)
    assert model.calls == 13  # one rendering per step, final pose included
    model.calls = 0
    refine_pose(**problem, config=config, observers=[Collect(wants={"patches"}), Collect()])
    assert model.calls == 13


def test_emitter_checks_observers():
    assert not Emitter().active and not Emitter().due(0, last=True)
    with pytest.raises(ValueError, match="unknown field"):
        Emitter([Collect(wants={"gradients"})])
    with pytest.raises(TypeError, match="on_event"):
        Emitter([object()])
    with pytest.raises(ValueError, match="emit_every"):
        Emitter([Collect()], emit_every=0)
    e = Emitter([Collect(wants={"codes"})], emit_every=4)
    assert e.wants("codes") and not e.wants("patches")
    assert [s for s in range(10) if e.due(s)] == [0, 4, 8] and e.due(9, last=True)


def test_recorder_round_trip(problem, tmp_path):
    rec = Recorder(wants={"patches", "codes"})
    refine_pose(**problem, config=JointConfig(iters=5, emit_every=2), observers=[rec])
    path = rec.save(tmp_path / "run.npz")
    assert path.exists()
    with np.load(path, allow_pickle=False) as data:  # readable without pickle
        assert "__meta__" in data.files
    again = Recorder.load(path)
    assert again.wants == rec.wants
    assert [type(e) for e in again.events] == [type(e) for e in rec.events]
    for a, b in zip(rec.events, again.events):
        for name in a.__dataclass_fields__:
            va, vb = getattr(a, name), getattr(b, name)
            if isinstance(va, np.ndarray):
                np.testing.assert_array_equal(va, vb)
                assert va.dtype == vb.dtype
            elif isinstance(va, PatchImages):
                for f in ("uv", "rendered", "observed", "residual", "mask"):
                    np.testing.assert_array_equal(getattr(va, f), getattr(vb, f))
            else:
                assert va == vb, name
    np.testing.assert_array_equal(again.history("refine", "total"), rec.history("refine", "total"))
    assert [s.step for s in again.steps("refine")] == [0, 2, 4, 5]
    assert again.poses("refine").shape == (4, 4, 4)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(DatasetError, match="junk.npz"):
        Recorder.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(2))
    with pytest.raises(DatasetError, match="other.npz"):
        Recorder.load(tmp_path / "other.npz")


def test_stage_progress_counts_nerfels_then_steps_out_of_the_budget(monkeypatch):
    """``nerfels demo`` printed "solving ... ..." and then nothing for the 16-45 s of its
    inversion and refinement (session 17).  ``StageProgress`` counts the inversion in Nerfels
    (one per ``StageEnd``), the refinement in steps out of ``joint.iters + 1``, ends a bar short
    when the solver stops early, and ignores events of no stage (matches, selection)."""
    import io
    import re

    from nerfels.solve.events import StageProgress

    monkeypatch.setenv("NERFELS_PROGRESS", "lines")
    out, T = io.StringIO(), np.eye(4)
    shown = StageProgress(file=out)
    for k in range(3):
        shown.on_event(StageStart("inversion", {"iters": 16}, T, nerfel=k))
        for i in range(17):
            shown.on_event(StepState("inversion", i, T, {}, 0.1, nerfel=k))
        shown.on_event(StageEnd("inversion", {}, T, 0.1, nerfel=k))
    shown.on_event(object())  # as a PnPMatches or Selection event: no stage, no line
    shown.on_event(StageStart("refine", {"joint": {"iters": 200}, "patch_model": {}}, T))
    for i in range(120):
        shown.on_event(StepState("refine", i, T, {}, 0.1))
    shown.on_event(StageEnd("refine", {}, T, 0.1))
    shown.close()
    lines = [re.sub(r", \d+\.\d s$| in \d+\.\d s$", "", ln) for ln in out.getvalue().splitlines()]
    assert lines == ["inversion: start (nerfel)", "inversion: 1 nerfel", "inversion: 2 nerfel",
                     "inversion: done, 3 nerfel",
                     "refine: 0/201 step", *[f"refine: {20 * k + 1}/201 step ({10 * k}%)" for k in range(1, 6)],
                     "refine: done, 120/201 step"]
    quiet = io.StringIO()
    hidden = StageProgress(disable=True, file=quiet)
    hidden.on_event(StageStart("refine", {"iters": 5}, T))
    hidden.close()
    assert quiet.getvalue() == ""
