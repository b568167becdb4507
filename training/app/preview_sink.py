"""The browser preview as a sink of a live run (`llt_jax.live.LiveRun`): `llt live --view` and `llt track
--view`. The preview lives with the app (viser, the video panels); the runtime takes any sink."""

from __future__ import annotations

import numpy as np

from training.app.preview import Preview, preview_camera


class PreviewSink:
    """Serves the preview (`training.app.preview.Preview`, its URL in `url`) from construction on, so that
    the calibration's status shows while the wearer stands; once the run has its tracker, the avatar is the
    tracker's leg chain and the camera view is turned by its mount. Each frame's image is the source
    frame's `colour` (None: none)."""

    def __init__(self, intrinsics: np.ndarray, image_size: tuple[int, int], port: int = 8080):
        self.intrinsics, self.image_size = np.asarray(intrinsics), tuple(int(v) for v in image_size)
        self.preview = Preview(camera=preview_camera(self.intrinsics, self.image_size), port=port)
        self.url = self.preview.url
        self._run = None
        self._tracker = None

    def open(self, run) -> None:
        self._run = run

    def send(self, index, detection, out) -> None:
        run = self._run
        status = {"calibration": run.calibration_label}
        if out is not None:
            if self._tracker is not run.tracker:  # calibrated: the wearer's legs, the camera's mount
                self._tracker = run.tracker
                tracker = run.tracker.tracker
                self.preview.skeleton = tracker.skeleton
                self.preview.camera = preview_camera(
                    self.intrinsics, self.image_size, np.asarray(tracker.T_waist_camera)
                )
            status["latency_ms"] = run.last_ms
        self.preview.update(
            out,
            colour=getattr(run.frame, "colour", None),
            markers=detection.markers,
            marker_visible=detection.marker_visible,
            status=status,
        )

    def close(self) -> None:
        self.preview.close()

    def summary(self) -> list[str]:
        return []
