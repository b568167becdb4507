"""The marker layout: where the three markers sit on each shoe, which way they face, their colours, which
marker is which for calibration, and the shoe's shape for the renderer.

The one place for the layout: the simulator's template, the visibility model, the vision front end's
colours, the standing calibration and the renderer's shoe all read it here, so that a new layout, or a
user's own shoes, is one `MarkerLayout`. NumPy (host side). Positions are in the foot frame (DESIGN.md:
origin at the ankle joint, x toward the toes, y left, z up when the foot is flat); left is index 0, right
index 1, and the right shoe is the left one mirrored in y.
"""

from __future__ import annotations

import dataclasses

import numpy as np

FEET = ("left", "right")
MARKERS = ("toe tip", "medial ball", "lateral ball")
TOE, MEDIAL, LATERAL = 0, 1, 2
"""Marker indices of the default layout, the same on both shoes."""


@dataclasses.dataclass(frozen=True)
class MarkerColour:
    """One marker's paint and its HSV threshold (OpenCV units: hue in [0, 180), saturation/value 0-255).

    A pixel belongs to the marker when its hue is within `hue_tol` of `hue` (circularly), its saturation
    is at least `s_min` and its value at least `v_min`. `saturation` and `value` describe the paint
    itself (used by the renderer)."""

    name: str
    hue: float
    hue_tol: float = 9.0
    s_min: float = 150.0
    v_min: float = 70.0
    saturation: float = 235.0
    value: float = 235.0


@dataclasses.dataclass(frozen=True)
class MarkerLayout:
    """Three markers on each shoe, described on the left shoe (the right one is its mirror image in y).

    Fields:
      names: the three markers' names.
      along: (3,) fraction of the shoe's length (heel to toe tip) ahead of the ankle joint.
      lateral_m: (3,) metres toward the left shoe's outside (+y).
      above_sole_m: (3,) metres above the floor with the foot flat.
      normals: (3, 3) outward surface normal under each marker (normalised on use).
      colours: six `MarkerColour`s in (foot, marker) order (the default: docs/vision.md's set).

    The standing calibration (`llt_jax.calibrate_template`) fits the layout's nominal shoe to the measured
    markers, so any three markers that are not collinear in the floor plane work.
    """

    names: tuple[str, str, str] = MARKERS
    along: tuple[float, float, float] = (0.68, 0.42, 0.40)
    lateral_m: tuple[float, float, float] = (0.0, -0.035, 0.043)
    above_sole_m: tuple[float, float, float] = (0.04, 0.045, 0.045)
    normals: tuple[tuple[float, float, float], ...] = ((0.6, 0.0, 0.8), (0.0, -0.6, 0.8), (0.0, 0.6, 0.8))
    colours: tuple[MarkerColour, ...] = (
        # left shoe: toe tip, medial ball, lateral ball (`MARKERS`); right shoe the same. Hues 30 units
        # (60 degrees) apart, so every marker has its own colour and left and right never share one.
        MarkerColour("left toe tip: red", 0.0),
        MarkerColour("left medial ball: green", 60.0),
        MarkerColour("left lateral ball: blue", 120.0),
        MarkerColour("right toe tip: yellow", 30.0),
        MarkerColour("right medial ball: cyan", 90.0),
        MarkerColour("right lateral ball: magenta", 150.0),
    )
    """The documented default colour set (docs/vision.md): the one home of the marker colours, which the
    detector (`llt_jax.vision.DetectorConfig`) and the renderer (`training.sim.render.RenderConfig`) take
    from `DEFAULT_LAYOUT` by default."""

    @property
    def n_markers(self) -> int:
        """Markers per shoe."""
        return len(self.names)


DEFAULT_LAYOUT = MarkerLayout()
"""The forefoot triple: the top of the toe tip and the upper edges of the shoe over the medial and lateral
ball of the foot (1st and 5th metatarsal heads). Chosen by the visibility study (docs/visibility.md): the
forefoot is what a waist camera sees past the shin and knee of a walking body, standing and walking, and
the triangle is wide enough for a well-conditioned 3-marker fit."""

DEFAULT_COLOURS: tuple[MarkerColour, ...] = DEFAULT_LAYOUT.colours
"""The default layout's colours in (foot, marker) order (a short name for `DEFAULT_LAYOUT.colours`)."""

# The array shapes every stage checks, derived from the layout (DESIGN.md, "Data contracts"): the fits,
# the detector, the simulator and the session format all take one frame's markers as MARKERS_SHAPE.
N_FEET = len(FEET)
N_MARKERS = DEFAULT_LAYOUT.n_markers
"""Markers per shoe (the Procrustes fits are written for three)."""
MARKERS_SHAPE = (N_FEET, N_MARKERS, 3)
"""One frame's marker positions (or a template): (2, 3, 3), feet, markers, xyz."""
VISIBLE_SHAPE = (N_FEET, N_MARKERS)
"""One frame's marker visibility: (2, 3)."""
N_MARKERS_TOTAL = N_FEET * N_MARKERS
"""Every marker of both shoes (6): the detector's colour labels, in (foot, marker) order."""


def shape_text(*dims: int | str) -> str:
    """A shape as messages write it: `shape_text("T", *MARKERS_SHAPE)` is "(T, 2, 3, 3)"."""
    return "(" + ", ".join(str(d) for d in dims) + ")"


_MIRROR = np.array([1.0, -1.0, 1.0])


def shoe_template(
    foot_length: float = 0.26,
    ankle_height: float = 0.09,
    rng: np.random.Generator | None = None,
    jitter: float = 0.004,
    layout: MarkerLayout = DEFAULT_LAYOUT,
) -> np.ndarray:
    """Marker positions (2, 3, 3) in each foot's frame.

    `foot_length` is the shoe's length (heel to toe tip, m), `ankle_height` the ankle joint's height
    above the floor with the shoe on. With `rng`, each marker moves by up to `jitter` m per axis (markers
    are stuck on by hand).
    """
    L, h = float(foot_length), float(ankle_height)
    left = np.array(
        [
            [a * L, y, -h + z]
            for a, y, z in zip(layout.along, layout.lateral_m, layout.above_sole_m, strict=True)
        ]
    )
    template = np.stack([left, left * _MIRROR])
    if rng is not None:
        template = template + rng.uniform(-jitter, jitter, size=template.shape)
    return template


def marker_normals(layout: MarkerLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """Outward unit normals (2, 3, 3) of the shoe surface under each marker, in the foot frame."""
    left = np.array(layout.normals, dtype=np.float64)
    left /= np.linalg.norm(left, axis=-1, keepdims=True)
    return np.stack([left, left * _MIRROR])


def shoe_shape(template_foot: np.ndarray, ankle_height: float, foot_length: float = 0.26) -> np.ndarray:
    """The renderer's shoe: two ellipsoids (2, 2, 3) = (centre, semi-axes) each, in the foot frame: a low,
    wide one for the sole and the upper from heel to toe, and a narrow, taller one for the heel counter and
    the ankle collar. The first is as wide and as high as the markers on it; each is shrunk until every
    marker centre is on or outside its surface, so that at least half of each marker shows."""
    L, floor = float(foot_length), -float(ankle_height)
    x0, x1 = -0.22 * L, 0.78 * L
    top = float(template_foot[:, 2].max()) + 0.008
    width = max(float(np.abs(template_foot[:, 1]).max()), 0.035)
    sole_c = np.array([0.5 * (x0 + x1), 0.0, floor + 0.5 * (top - floor) * 0.7])
    sole_a = np.array([0.5 * (x1 - x0), width, 0.5 * (top - floor) * 1.3])
    heel_c = np.array([x0 + 0.05, 0.0, floor + 0.06])
    heel_a = np.array([0.05, 0.75 * width, 0.07])
    shapes = []
    for c, a in ((sole_c, sole_a), (heel_c, heel_a)):
        rho = np.sqrt(np.sum(((template_foot - c) / a) ** 2, -1))
        shapes.append((c, a * min(1.0, float(rho.min()) * 0.99)))
    return np.array(shapes)
