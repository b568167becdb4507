"""What the colour image looks like: materials, the tiled floor texture, lighting and exposure.

`floor_texture(rng, colours)` paints four floor materials whose hues sit near and between the markers'
(so a tracker cannot rely on hue alone); `shade(scene, hits, light, T_world_camera)` gives the linear RGB
of the ray-cast hits (the textured floor under a moving lamp, Lambert + Phong for markers, shoes and
trousers); `exposure_gain(t, steps, enabled)` is the camera's slow exposure drift and sudden
auto-exposure steps; `hsv_rgb` converts a marker colour. Batching: numpy and OpenCV over one frame.
"""

from __future__ import annotations

import cv2
import numpy as np

from llt_jax.markers import N_MARKERS_TOTAL, MarkerColour
from training.sim.raycast import Hits, Scene


def hsv_rgb(h: float, s: float, v: float) -> np.ndarray:
    """OpenCV HSV (h in [0, 180), s, v in [0, 255]) -> RGB float in [0, 1]."""
    px = np.uint8([[[int(round(h)) % 180, int(round(s)), int(round(v))]]])
    return cv2.cvtColor(px, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float64) / 255.0


def floor_texture(
    rng: np.random.Generator, colours: tuple[MarkerColour, ...], size: int = 1024
) -> np.ndarray:
    """A tiling floor texture (size, size, 3) float32 RGB in four materials, so a walk crosses several:
    wood planks (orange-brown, near the red and yellow markers' hues), grey concrete, a checker of
    desaturated green and cyan tiles with grout, and a rug striped in hues halfway between the markers'
    with desaturated spots of each marker's own hue. A tracker has to use saturation, size and shape,
    not hue alone."""
    yy, xx = (np.mgrid[0:size, 0:size] / size).astype(np.float32)

    def noise(scale: int, amp: float) -> np.ndarray:
        n = rng.standard_normal((scale, scale)).astype(np.float32)
        return amp * cv2.resize(n, (size, size), interpolation=cv2.INTER_CUBIC)

    ones = np.ones_like(xx)
    plank = np.floor(yy * 24)
    grain = 0.08 * np.sin(xx * 300 + noise(16, 3.0)) + noise(64, 0.04)
    wood = np.stack([12 + 3 * np.sin(plank * 1.7), 150 * ones, 150 + 60 * grain], -1)
    concrete = np.stack([100 * ones, 12 * ones, 140 + noise(32, 12) + noise(128, 6)], -1)
    tile = (np.floor(xx * 16) + np.floor(yy * 16)) % 2
    grout = np.minimum(np.abs((xx * 16) % 1 - 0.5), np.abs((yy * 16) % 1 - 0.5)) > 0.47
    tiles = np.stack([45 + 30 * tile, 60 + 20 * tile, 170 + noise(64, 5) - 70 * grout], -1)
    stripe = (np.floor(yy * 40) % 6).astype(np.int64)
    between = np.array([(c.hue + (15 if k % 2 else -15)) % 180 for k, c in enumerate(colours)], np.float32)
    rug = np.stack([between[stripe], 170 * ones, 120 + noise(64, 6)], -1)
    for k in range(len(colours)):
        for _ in range(6):  # six spots of each marker's colour
            centre = (int(rng.integers(size)), int(rng.integers(size)))
            radius = int(rng.uniform(0.01, 0.03) * size)
            cv2.circle(rug, centre, radius, (float(colours[k].hue), 70.0, 170.0), -1)
    quadrant = (xx >= 0.5).astype(np.int64) + 2 * (yy >= 0.5).astype(np.int64)
    hsv = np.choose(quadrant[..., None], [wood, concrete, tiles, rug])
    hsv[..., 1:] = np.clip(hsv[..., 1:], 0, 255)
    hsv[..., 0] = np.mod(hsv[..., 0], 180)
    rgb = cv2.cvtColor(np.round(hsv).astype(np.uint8), cv2.COLOR_HSV2RGB).astype(np.float32) / 255.0
    return cv2.GaussianBlur(rgb, (3, 3), 0.8)


def shade(scene: Scene, hits: Hits, light: np.ndarray, T_world_camera: np.ndarray) -> np.ndarray:
    """Linear RGB (H, W, 3) float32 (before exposure) of the hits: textured floor under a lamp, Lambert +
    Phong objects. `light` (5,): unit direction toward the light in the camera frame, then the lamp's
    world x, y over the floor."""
    dirs, obj = hits.dirs, hits.obj
    rgb = np.zeros(dirs.shape, np.float32)
    fl = obj == -1
    if fl.any():
        p_camera = dirs[fl] * hits.t[fl, None]
        p_world = p_camera @ T_world_camera[:3, :3].T.astype(np.float32) + T_world_camera[:3, 3].astype(
            np.float32
        )
        n = len(p_world)
        rows = -(-n // 1024)  # remap wants maps under 32767 wide: fold the list of points into rows
        mx = np.zeros(rows * 1024, np.float32)
        my = np.zeros(rows * 1024, np.float32)
        mx[:n], my[:n] = p_world[:, 0] * scene.tex_scale, p_world[:, 1] * scene.tex_scale
        tex = cv2.remap(
            scene.texture,
            mx.reshape(rows, 1024),
            my.reshape(rows, 1024),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_WRAP,
        ).reshape(-1, 3)[:n]
        # a soft pool of light from a lamp that moves over the floor
        pool = 0.75 + 0.35 * np.exp(
            -((p_world[:, 0] - light[3]) ** 2 + (p_world[:, 1] - light[4]) ** 2) / 4.0
        )
        rgb[fl] = tex * pool[:, None]
    objs = obj >= 0
    if objs.any():
        n = hits.normal[objs]
        ldir = light[:3].astype(np.float32)
        lam = np.clip(n @ ldir, 0, 1)[:, None]
        half = ldir - dirs[objs]
        half /= np.linalg.norm(half, axis=-1, keepdims=True)
        spec = (np.clip(np.sum(n * half, -1), 0, 1) ** 40)[:, None]
        ids = obj[objs]
        base = np.zeros((len(ids), 3), np.float32)
        diffuse = np.full((len(ids), 1), 0.6, np.float32)
        shine = np.zeros((len(ids), 1), np.float32)
        for label in range(N_MARKERS_TOTAL):
            sel = ids == label
            base[sel], diffuse[sel], shine[sel] = scene.marker_rgb.reshape(-1, 3)[label], 0.75, 0.5
        for f in range(2):
            sel = ids == 10 + f
            base[sel], diffuse[sel], shine[sel] = scene.shoe_rgb[f], 0.65, 0.15
        sel = ids >= 20
        base[sel] = scene.trouser_rgb
        ambient = np.where(ids[:, None] >= 20, 0.3, 0.35).astype(np.float32)
        rgb[objs] = base * (ambient + diffuse * lam) + shine * spec
    return rgb


def exposure_gain(t: float, steps: np.ndarray, enabled: bool) -> float:
    """The colour gain at time `t` (s): a slow drift times the auto-exposure `steps` (n, 2) (time, gain)
    already passed, clipped to 0.55-1.6; 1 when not `enabled`."""
    if not enabled:
        return 1.0
    gain = 1.0 + 0.2 * np.sin(2 * np.pi * t / 9.0) + 0.08 * np.sin(2 * np.pi * t / 2.3)
    gain *= np.prod(np.where(steps[:, 0] <= t, steps[:, 1], 1.0))
    return float(np.clip(gain, 0.55, 1.6))
