"""The floor normal and the foot fits: markers in the camera frame to foot poses and the LLT's features."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from kinematics._geometry import make_transform

from .._procrustes import features_from_fit, fit_feet
from ._base import Signals, Stateless, stage


@stage
class Floor(Stateless):
    """Reads `floor_normal_camera` (measured, NaN where unknown); writes `normal`: that normal, or where it
    is missing or not finite the upright mount's up (a sensor stage after it may replace it)."""

    name = "floor"
    T_waist_camera: Array
    """Shape: (4, 4). The camera mount."""

    def __call__(self, signals: Signals) -> Signals:
        normal = signals["floor_normal_camera"]
        default = self.T_waist_camera[:3, :3].T @ jnp.array([0.0, 0.0, 1.0], jnp.float32)
        norm = jnp.linalg.norm(jnp.where(jnp.isfinite(normal), normal, 0.0), axis=-1, keepdims=True)
        ok = jnp.all(jnp.isfinite(normal), axis=-1, keepdims=True) & (norm > 0.5)
        return {**signals, "normal": jnp.where(ok, normal, default)}


@stage
class FootFits(Stateless):
    """Reads `markers`, `marker_visible`, `normal`; writes each foot's `features` (2, 9), `visible` (2,),
    `fit_kind` (2,) and `T_camera_foot` (2, 4, 4) (`fit_feet`, `features_from_fit`; DESIGN.md)."""

    name = "fits"
    template: Array
    """Shape: (2, M, 3). Marker positions in each foot's frame (standing calibration)."""

    def __call__(self, signals: Signals) -> Signals:
        normal = signals["normal"]
        fit = fit_feet(signals["markers"], signals["marker_visible"], self.template, normal)
        features, visible = features_from_fit(fit, normal)
        return {
            **signals,
            "features": features,
            "visible": visible,
            "fit_kind": fit.fit_kind,
            "T_camera_foot": make_transform(fit.R_camera_foot, fit.t_camera_foot),
        }
