"""``trajectory.frame_view``: every camera of a trajectory projects inside the visible
part of the first screen (between the two panels at 1400 x 900), near its centre."""

from __future__ import annotations

import numpy as np

from nerfels_viz.viser_app.trajectory import VISIBLE_FRACTION, VIEW_ASPECT, VIEW_FOV_DEG, frame_view


def _project(points, position, look_at, up=(0.0, -1.0, 0.0)):
    """Normalised image coordinates (x right in [-1, 1] over the width, y over the height) of
    a pinhole at ``position`` looking at ``look_at`` with the vertical fov of the view."""
    f = look_at - position
    f = f / np.linalg.norm(f)
    r = np.cross(f, np.asarray(up, float))
    r = r / np.linalg.norm(r)
    u = np.cross(r, f)
    d = points - position
    z = d @ f
    t = np.tan(np.radians(VIEW_FOV_DEG) / 2)
    return (d @ r) / z / (t * VIEW_ASPECT), (d @ u) / z / t, z


def test_the_trajectory_fits_the_visible_part_of_the_view():
    rng = np.random.default_rng(0)
    # a walk 6 m long, 2 m wide, offset far from the anchor camera (the old view's centre)
    walk = np.stack([np.linspace(3.0, 9.0, 50), rng.uniform(-0.2, 0.2, 50), np.linspace(1.0, 3.0, 50)], 1)
    position, look_at = frame_view(walk)
    x, y, z = _project(walk, position, look_at)
    assert (z > 0).all()
    assert np.abs(x).max() <= VISIBLE_FRACTION and np.abs(y).max() <= 1.0, (np.abs(x).max(), np.abs(y).max())
    assert np.abs(x).max() > 0.25 * VISIBLE_FRACTION  # not a speck: the view is zoomed to it
    np.testing.assert_allclose(look_at, 0.5 * (walk.min(0) + walk.max(0)))
    pos, at = frame_view(np.zeros((0, 3)))
    assert np.isfinite(pos).all() and np.isfinite(at).all()
