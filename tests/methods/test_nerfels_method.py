"""The ``nerfels`` method on a tiny trained model: stages and extras, lambda 0 equals
reprojection-only refinement, observers see inversion and refine, options and model
errors, and ``run_evaluation`` end to end with a failed PnP as a failed pair."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from nerfels.data.pairs import PairRecord, write_pairs_csv
from nerfels.data.readers import open_sequence
from nerfels.errors import ConfigError
from nerfels.eval.harness import run_evaluation
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.methods import MethodContext, available_methods, get_method
from nerfels.solve.joint import JointConfig
from nerfels.solve.events import Recorder, StageEnd, StageStart

from ._selection import assert_grid_selection

# preset=paper: the paper's Adam, whose fixed iteration count these tests pin (the default,
# ``fast``, is LM and stops when converged: tests/solve/test_lm_damping.py)
FAST = {"preset": "paper", "iters": 20, "inversion_iters": 8, "inversion_hypotheses": 2, "patch_size": 8}


@pytest.fixture(autouse=True)
def _one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _context(scene, **options):
    return MethodContext(features="gt", keypoint_noise_px=1.0, seed=3, model_path=scene.model,
                         options={**FAST, **options})


def test_registered_and_needs_a_model(nerfels_scene, tmp_path):
    assert "nerfels" in available_methods()
    with pytest.raises(ConfigError, match="needs a trained model"):
        get_method("nerfels", MethodContext(features="gt"))
    missing = tmp_path / "nope.pt"
    with pytest.raises(ConfigError, match="nope.pt"):
        get_method("nerfels", MethodContext(features="gt", model_path=missing))
    bad = tmp_path / "bad.pt"
    bad.write_text("not a model")
    with pytest.raises(ConfigError, match="bad.pt"):
        get_method("nerfels", MethodContext(features="gt", model_path=bad))


def test_options_are_parsed_and_checked(nerfels_scene):
    m = get_method("nerfels", _context(nerfels_scene, renderer="mlp", inversion_preset="cpu", inversion_rays="256",
                                       inversion_coarse="6", render_coarse="10", lambda_photo="5", grid="4x3",
                                       use_up="false", ransac_px="6"))
    assert m.patches.options["renderer"] == "mlp" and m.patches.options["use_up"] is False
    inv = m.patches.inversion
    assert (inv.iters, inv.n_hypotheses, inv.ray_budget, inv.n_coarse) == (8, 2, 256, 6)
    assert inv.crop_size == 12  # the model's mined crop size, read from its mined set
    assert m.patches.render.n_coarse == 10 and m.joint.lambda_photo == 5.0 and m.selection.grid == (4, 3)
    assert m.pnp.pnp_config.ransac_px == 6.0
    d = get_method("nerfels", MethodContext(features="gt", model_path=nerfels_scene.model))
    inv = d.patches.inversion
    assert (inv.n_hypotheses, inv.iters, inv.ray_budget) == (4, 30, 512)  # the "pair" preset
    assert d.joint == JointConfig.preset("fast") and d.patches.options["renderer"] == "baked"  # the default since #21
    with pytest.raises(ConfigError, match="renderer"):
        get_method("nerfels", _context(nerfels_scene, renderer="gpu"))
    with pytest.raises(ConfigError, match="unknown inversion preset"):
        get_method("nerfels", _context(nerfels_scene, inversion_preset="fast"))
    with pytest.raises(ConfigError, match="nerfels method's own options"):
        get_method("nerfels", _context(nerfels_scene, bogus=1))


def test_pair_end_to_end_with_observers(nerfels_scene):
    seq = open_sequence(nerfels_scene.seq)
    ref, query = seq[0], seq[1]
    method = get_method("nerfels", _context(nerfels_scene))
    rec = Recorder()
    res = method.estimate(ref, query, observers=[rec])
    assert res.status == "ok", res.reason
    assert set(res.seconds) == {"features", "pnp", "select", "invert", "bake", "refine"}
    pnp = get_method("pnp", MethodContext(features="gt", keypoint_noise_px=1.0, seed=3)).estimate(ref, query)
    np.testing.assert_array_equal(res.T_query_ref_init, pnp.T_query_ref)  # same seed, same PnP
    # accurate against the scene's exact poses (the frames are 0.32 m / 20.6 deg apart);
    # measured PnP 0.0255 m / 0.370 deg, refined 0.0230 m / 0.499 deg: this 400-step model
    # moves the pose, it does not improve it (docs/results.md §3.2 on the CPU-trained models)
    T_gt = np.linalg.inv(query.T_world_cam) @ ref.T_world_cam
    t_err, r_err = pose_errors_np(res.T_query_ref, T_gt)
    assert t_err < 0.025 and r_err < 0.55, (t_err, r_err)
    t0_err, r0_err = pose_errors_np(res.T_query_ref_init, T_gt)
    assert t0_err < 0.028 and r0_err < 0.41, (t0_err, r0_err)
    ex = res.extras
    n = ex["n_selected"]
    assert 1 <= n <= 6 and len(ex["inversion"]) == n and ex["renderer"] == "baked" and ex["up_known"]
    for inv in ex["inversion"]:
        assert np.isfinite(inv["loss_final"]) and 0 <= inv["nearest_l2"] <= 2 and inv["nearest_code"] >= 0
    assert ex["iterations"] == 20 and set(ex["loss_initial"]) == {"reprojection", "photometric", "total"}
    # one Nerfel per cell of the 8 x 6 grid over the 160 x 120 reference: the reference
    # selection over the same PnP stage, with the method's usable rule (a sphere in front)
    st = method.pnp.solve(ref, query)
    depth = st.lifted.depth
    usable = st.inliers & np.isfinite(depth) & (depth > 1.05 * float(method.patches.model.radius))
    assert ex["skipped"] == [] and n == 6
    assert_grid_selection(ex["selected"], st.matches.xy_ref, st.matches.kp_ref.scores[st.matches.idx_ref], usable,
                          ref.width, ref.height)
    assert ex["loss_initial"]["photometric"] > 0 and ex["refine"]["status"] == "ok"
    # the Recorder holds the whole pair: one inversion stage per Nerfel, then the refinement
    starts = [e for e in rec.events if isinstance(e, StageStart)]
    assert [e.stage for e in starts] == ["inversion"] * n + ["refine"]
    assert [e.nerfel for e in starts[:-1]] == list(range(n))
    assert len(rec.steps("inversion", nerfel=0)) == 8 + 1 and len(rec.steps("refine")) == 21
    assert starts[-1].info["n_patches"] == n and starts[-1].config["patch_model"]["renderer"] == "baked"
    end = rec.events[-1]
    assert isinstance(end, StageEnd) and end.stage == "refine"
    np.testing.assert_array_equal(end.T_query_ref, res.T_query_ref)


def test_lambda_zero_is_reprojection_only_refinement(nerfels_scene):
    from nerfels.geometry.camera import PinholeCamera
    from nerfels.solve.joint import refine_pose

    seq = open_sequence(nerfels_scene.seq)
    ref, query = seq[2], seq[3]
    method = get_method("nerfels", _context(nerfels_scene, lambda_photo=0, iters=30))
    res = method.estimate(ref, query)
    assert res.status == "ok" and res.extras["n_selected"] >= 1
    st = method.pnp.solve(ref, query)
    cam = PinholeCamera.from_K(query.K, query.width, query.height)
    only = refine_pose(st.pnp.T_query_ref, st.lifted.points[st.inliers], st.matches.xy_query[st.inliers], cam,
                       config=method.joint)
    np.testing.assert_allclose(res.T_query_ref, only.T_query_ref, rtol=0, atol=1e-12)
    assert res.extras["loss_final"]["reprojection"] == pytest.approx(only.loss_final["reprojection"], rel=1e-12)


def test_mlp_renderer_agrees_with_baked(nerfels_scene):
    """Same inversion (same seeds), MLP vs baked rendering in the refinement: the initial
    photometric losses agree to the baking error and both refinements run."""
    seq = open_sequence(nerfels_scene.seq)
    ref, query = seq[4], seq[5]
    out = {}
    for r in ("baked", "mlp"):
        res = get_method("nerfels", _context(nerfels_scene, renderer=r, iters=3)).estimate(ref, query)
        assert res.status == "ok" and res.extras["renderer"] == r
        out[r] = res
    assert out["mlp"].seconds["bake"] == 0.0
    a, b = (out[r].extras["loss_initial"]["photometric"] for r in ("baked", "mlp"))
    assert a == pytest.approx(b, rel=0.25), (a, b)


def test_through_the_harness_and_failed_pnp(nerfels_scene, tmp_path):
    names = [f"frame-{i:06d}" for i in range(12)]
    pairs = tmp_path / "pairs.csv"
    write_pairs_csv(pairs, [PairRecord(names[i], names[i + 1], 0.5, 10.0, 0.3) for i in (0, 6)])
    ctx = _context(nerfels_scene)
    out = run_evaluation(nerfels_scene.seq, pairs, "nerfels", ctx, tmp_path / "run", progress=False)
    assert out["summary"]["n_failed"] == 0
    for rec in out["pairs"]:
        assert rec["status"] == "ok" and np.isfinite(rec["r_err_deg"]) and np.isfinite(rec["r_err_init_deg"])
        assert {"features", "pnp", "select", "invert", "bake", "refine"} <= set(rec["seconds"])
        assert rec["extras"]["n_selected"] >= 1 and len(rec["extras"]["inversion"]) == rec["extras"]["n_selected"]
    # PnP cannot succeed with 10^6 required matches: failed pairs, no exception, no refinement
    bad = MethodContext(features="gt", model_path=nerfels_scene.model, options={**FAST, "min_matches": 10**6})
    out = run_evaluation(nerfels_scene.seq, pairs, "nerfels", bad, tmp_path / "fail", progress=False)
    assert out["summary"]["n_failed"] == 2
    for rec in out["pairs"]:
        assert rec["status"] == "failed" and "traceback" not in rec and rec["reason"]
        assert "refine" not in rec["seconds"] and rec["T_query_ref"] is None


def test_hybrid_renderers_and_bake_views(nerfels_scene):
    """docs/results.md §3.42's variants run through the method: each renderer's patches take
    density and colour where it says; ``mlp_view=fixed`` shades along the reference view;
    ``bake_colour=per_voxel`` and ``view_from=start`` change the bake (a start at the truth
    shades it for the true query camera); a wrong value is one line naming the option."""
    from nerfels.methods.stages import RefinementCapture
    from nerfels.solve.nerfel_patches import view_directions

    seq = open_sequence(nerfels_scene.seq)
    ref, query = seq[4], seq[5]

    def run(start="pnp", **options):
        cap = RefinementCapture()
        ctx = dataclasses.replace(_context(nerfels_scene, iters=2, **options), start=start)
        res = get_method("nerfels", dataclasses.replace(ctx, refinement_capture=cap)).estimate(ref, query)
        assert res.status == "ok", res.reason
        return res, cap.patch_model

    base, pm0 = run()
    loss = {"baked": base.extras["loss_initial"]["photometric"]}
    for r, parts in (("mlp", ("mlp", "mlp")), ("baked-density", ("baked", "mlp")), ("baked-colour", ("mlp", "baked"))):
        res, pm = run(renderer=r)
        assert res.extras["renderer"] == r and (pm.density, pm.colour) == parts and pm.config()["renderer"] == r
        assert (res.seconds["bake"] == 0.0) == (r == "mlp")
        loss[r] = res.extras["loss_initial"]["photometric"]
    # every variant renders the same Nerfels: their starting costs agree to the bake's error
    assert max(loss.values()) < 1.3 * min(loss.values()), loss
    _, pf = run(renderer="mlp", mlp_view="fixed")
    torch.testing.assert_close(pf.view_dirs, view_directions(pf.T_ref_nerfel).to(pf.view_dirs.dtype))
    _, pv = run(bake_colour="per_voxel")
    assert not torch.equal(pv.baked.atlas, pm0.baked.atlas)
    torch.testing.assert_close(pv.baked.atlas[:, 0], pm0.baked.atlas[:, 0], rtol=0, atol=0)  # same density
    # view_from=start at the truth: the colour shaded for the true query camera, the density as before
    from nerfels.geometry.numpy_ops import nearest_rigid, relative_pose
    from nerfels.render.baked import BakeConfig
    from nerfels.solve.nerfel_patches import bake_nerfels
    from nerfels.train import load_model

    _, ps = run(view_from="start", start="gt")
    T_gt = torch.from_numpy(nearest_rigid(relative_pose(ref.T_world_cam, query.T_world_cam)))
    model = load_model(nerfels_scene.model)
    want = bake_nerfels(model.decoder, ps.codes(), T_gt @ ps.T_ref_nerfel,
                        BakeConfig(resolution=32, radius=float(model.radius)))
    torch.testing.assert_close(ps.baked.atlas, want.atlas, rtol=0, atol=1e-6)
    assert not torch.equal(ps.baked.atlas[:, 1:], pm0.baked.atlas[:, 1:])
    for key, bad in (("mlp_view", "ray"), ("view_from", "query"), ("bake_colour", "voxel"),
                     ("renderer", "hybrid")):
        with pytest.raises(ConfigError, match=key):
            get_method("nerfels", _context(nerfels_scene, **{key: bad}))


def test_pe_anneal_runs_warm_started_stages(nerfels_scene):
    """``pe_anneal`` (docs/results.md §3.45): one refinement per window position against the
    windowed MLP, each started where the last ended, then the trained field's; the last one
    starts at the last stage's end; bad values are one line naming the option."""
    from nerfels.methods.stages import RefinementCapture

    seq = open_sequence(nerfels_scene.seq)
    ref, query = seq[4], seq[5]
    cap = RefinementCapture()
    ctx = _context(nerfels_scene, iters=3, renderer="mlp", pe_anneal="1,2.5")
    res = get_method("nerfels", dataclasses.replace(ctx, refinement_capture=cap)).estimate(ref, query)
    assert res.status == "ok", res.reason
    warm = res.extras["warm_starts"]
    assert [w["pe_alpha"] for w in warm] == [1.0, 2.5] and res.extras["pe_anneal"] == "1,2.5"
    assert res.extras["iterations"] == sum(w["iterations"] for w in warm) + res.extras["refine"]["iterations"]
    assert all(w["iterations"] >= 1 for w in warm)
    # the final refinement is against the trained field (no window), from where the stages ended
    assert cap.patch_model.decoder is not None and "pe_alpha" not in cap.patch_model.config()
    assert not np.allclose(cap.st.pnp.T_query_ref, res.T_query_ref_init)
    np.testing.assert_allclose(cap.st.pnp_pose, res.T_query_ref_init)  # sigma_px still measured at PnP's pose
    # baked-colour windows the MLP density
    res_bc = get_method("nerfels", _context(nerfels_scene, iters=2, renderer="baked-colour",
                                            pe_anneal="2")).estimate(ref, query)
    assert res_bc.status == "ok" and [w["pe_alpha"] for w in res_bc.extras["warm_starts"]] == [2.0]
    # off: no stages
    plain = get_method("nerfels", _context(nerfels_scene, iters=2, renderer="mlp")).estimate(ref, query)
    assert "warm_starts" not in plain.extras
    for bad, why in (("a,b", "numbers"), ("4", r"\[0, 4\)"), ("-1", r"\[0, 4\)"), ("2,1", "increase"),
                     ("nan", r"\[0, 4\)")):
        with pytest.raises(ConfigError, match=f"pe_anneal.*{why}"):
            get_method("nerfels", _context(nerfels_scene, renderer="mlp", pe_anneal=bad))
    with pytest.raises(ConfigError, match="pe_anneal.*renderer=baked"):
        get_method("nerfels", _context(nerfels_scene, pe_anneal="2"))


def test_geometry_and_appearance_hybrids(nerfels_scene):
    """docs/results.md §3.71's 2 x 2 through the method: ``appearance=reference`` keeps the
    Nerfels' pixels and mask and colours them by the reference; ``geometry=depth`` splats the
    reference depth around the Nerfels' centres on their pixels (``appearance=reference``:
    the oracle there, ``field``: the Nerfels' reference-view colour); the defaults are the
    Nerfels bit for bit; a wrong value is one line naming the option."""
    from nerfels.methods.stages import RefinementCapture
    from nerfels.solve.nerfel_patches import ReferenceColourPatches
    from nerfels.solve.splat import SplatPatches

    seq = open_sequence(nerfels_scene.seq)
    ref, query = seq[4], seq[5]

    def run(**options):
        cap = RefinementCapture()
        ctx = _context(nerfels_scene, iters=2, **options)
        res = get_method("nerfels", dataclasses.replace(ctx, refinement_capture=cap)).estimate(ref, query)
        assert res.status == "ok", res.reason
        return res, cap.patch_model

    base, pm0 = run()
    same, _ = run(geometry="field", appearance="field")
    assert np.array_equal(same.T_query_ref, base.T_query_ref)
    rc, prc = run(appearance="reference")
    assert isinstance(prc, ReferenceColourPatches) and torch.equal(prc.uv, pm0.uv)
    assert rc.extras["appearance"] == "reference"
    # coloured by the reference frame (not the query's): the same Nerfels coloured by each frame's
    # image here, at the solve's end pose, against the method's patches
    from nerfels.geometry.camera import PinholeCamera
    from nerfels.solve.patches import image_tensor

    T = torch.as_tensor(np.asarray(rc.T_query_ref, np.float64))
    got = prc.predict(T)
    assert int(got.mask.sum()) > 100
    for frame, same in ((ref, True), (query, False)):
        want = ReferenceColourPatches(pm0, image_tensor(frame.rgb), PinholeCamera.from_K(ref.K, ref.width, ref.height))
        close = torch.allclose(got.colour[got.mask], want.predict(T).colour[got.mask], rtol=0, atol=1e-9)
        assert close == same, frame.name
    dr, pdr = run(geometry="depth", appearance="reference")
    df, pdf = run(geometry="depth")
    for pm in (pdr, pdf):
        assert isinstance(pm, SplatPatches) and torch.equal(pm.uv, pm0.uv)
        np.testing.assert_allclose(pm.centres, pm0.T_ref_nerfel[:, :3, 3].numpy(), rtol=0, atol=0)
    assert torch.equal(pdr.clouds.points, pdf.clouds.points) and not torch.equal(pdr.clouds.colour, pdf.clouds.colour)
    # all four render the same scene at the same pose: their starting costs are alike
    loss = [r.extras["loss_initial"]["photometric"] for r in (base, rc, dr, df)]
    assert max(loss) < 3 * min(loss), loss
    for key, bad in (("geometry", "plane"), ("appearance", "query")):
        with pytest.raises(ConfigError, match=key):
            get_method("nerfels", _context(nerfels_scene, **{key: bad}))
    with pytest.raises(ConfigError, match="pe_anneal"):
        get_method("nerfels", _context(nerfels_scene, renderer="mlp", pe_anneal="4", appearance="reference"))
