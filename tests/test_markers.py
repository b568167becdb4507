"""The marker layout (llt_jax._markers) and the visibility figures (training.sim.visibility)."""

from __future__ import annotations

import numpy as np

import llt_jax as L
from kinematics import geometry as geo
from llt_jax._markers import shoe_shape
from llt_jax._metrics import STAND, STRAIGHT
from training.sim import visibility

TOP_EDGES = L.MarkerLayout(
    names=("medial toe cap", "lateral ball", "medial mid-foot"),
    along=(0.62, 0.42, 0.22),
    lateral_m=(-0.022, 0.043, -0.033),
    above_sole_m=(0.045, 0.045, 0.065),
    normals=((0.35, -0.35, 0.87), (0.0, 0.6, 0.8), (0.0, -0.55, 0.83)),
)


def test_a_layout_is_one_description_of_the_left_shoe():
    t = L.shoe_template(0.28, 0.1, layout=TOP_EDGES)
    np.testing.assert_allclose(t[0, :, 0], np.array(TOP_EDGES.along) * 0.28)
    np.testing.assert_allclose(t[0, :, 1], TOP_EDGES.lateral_m)
    np.testing.assert_allclose(t[0, :, 2], np.array(TOP_EDGES.above_sole_m) - 0.1)
    np.testing.assert_allclose(t[1], t[0] * [1, -1, 1])
    n = L.markers.marker_normals(TOP_EDGES)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0)
    np.testing.assert_allclose(n[1], n[0] * [1, -1, 1])
    assert len(L.DEFAULT_LAYOUT.colours) == 6 and len({c.hue for c in L.DEFAULT_LAYOUT.colours}) == 6


def test_the_detector_and_the_renderer_take_their_colours_from_the_layout():
    from llt_jax.vision import DetectorConfig
    from training.sim.render import RenderConfig

    assert DetectorConfig().colours is L.DEFAULT_LAYOUT.colours
    assert RenderConfig().colours is L.DEFAULT_LAYOUT.colours
    assert L.markers.DEFAULT_COLOURS is L.DEFAULT_LAYOUT.colours


def test_the_renderer_shoe_carries_every_marker_on_or_outside_its_surface():
    for layout in (L.DEFAULT_LAYOUT, TOP_EDGES):
        t = L.shoe_template(0.27, 0.09, layout=layout)[0]
        shapes = shoe_shape(t, 0.09, 0.27)
        assert shapes.shape == (2, 2, 3)
        for centre, axes in shapes:
            rho = np.sqrt(np.sum(((t - centre) / axes) ** 2, -1))
            assert np.all(rho >= 0.99 - 1e-9)
            assert np.all(axes > 0)


def test_calibration_fits_any_layout():
    """The standing calibration of a custom layout recovers its template (planar fit of the nominal shoe)."""
    template = L.shoe_template(layout=TOP_EDGES)
    up = np.array([0.0, -0.6, -0.8])
    F = np.asarray(geo.floor_frame(up), np.float64)
    R = F @ np.asarray(geo.rot_z(np.array([0.3, -0.2])), np.float64)
    t = np.array([[0.1, 0.4, 0.6], [-0.1, 0.4, 0.6]])
    markers = np.einsum("fij,fkj->fki", R, template) + t[:, None]
    markers = np.broadcast_to(markers, (5, 2, 3, 3))
    cal = L.calibrate_template(markers, np.ones((5, 2, 3), bool), up, layout=TOP_EDGES)
    np.testing.assert_allclose(cal.template, template, atol=1e-5)
    np.testing.assert_allclose(cal.T_camera_foot[:, :3, :3], R, atol=1e-5)


def test_visibility_figures_count_pairs_three_marker_fits_and_gaps():
    T = 10
    visible = np.zeros((T, 2, 3), bool)
    visible[0:4, 0, :2] = True  # left foot fitted (2 markers) in frames 0-3: pairs at 0, 1, 2
    visible[6:10, 1, :] = True  # right foot, 3 markers, frames 6-9: pairs at 6, 7, 8
    segment = np.full(T, STRAIGHT)
    f = visibility.figures(visible, segment)
    # walking frames 0-8 (the last has no next one): pairs at 0, 1, 2, 6, 7, 8
    assert f["walking_frames"] == 9
    np.testing.assert_allclose(f["pair"], 6 / 9)
    np.testing.assert_allclose(f["three"], 3 / 9)  # frames 6, 7, 8 of the walking ones
    assert f["gap_median_frames"] == 3.0  # frames 3, 4, 5
    assert np.isnan(f["stand_all_six"])
    segment[:2] = STAND
    visible[:2] = True
    f = visibility.figures(visible, segment)
    assert f["standing_frames"] == 2 and f["stand_all_six"] == 1.0
    assert visibility.standing_calibration_ok(visible, fps=2.0, seconds=1.0, min_frames=2)
    assert not visibility.standing_calibration_ok(visible, fps=4.0, seconds=1.0, min_frames=3)
