"""The vision front end: coloured shoe markers in an RGB-D frame -> `markers` / `marker_visible` (§3.2.1).

NumPy and OpenCV at this boundary (no JAX): a frame is segmented in HSV, each of the six markers by its
own hue range, saturation and value floor; blobs are kept by area and shape, given a robust depth and
back-projected; two candidates for one marker are resolved by the previous frame and the template's
distances, or the marker is reported invisible. Loaded on first use (`llt_jax.vision`), so that
`import llt_jax` does not load OpenCV. Shapes follow DESIGN.md: per frame markers (2, 3, 3) in the
camera frame (metres), visibility (2, 3), floor normal (3,).

    state = DetectorState.initial()
    for frame in llt_jax.recording.open_recording(path):
        det, state = track_frame(frame, state, DetectorConfig(), template)
"""

from .._markers import DEFAULT_COLOURS as DEFAULT_COLOURS
from .._markers import MarkerColour as MarkerColour
from ._calibrate import calibrate_colours as calibrate_colours
from ._calibrate import standing_template as standing_template
from ._calibrate import walking_template as walking_template
from ._config import Detection as Detection
from ._config import DetectorConfig as DetectorConfig
from ._config import DetectorState as DetectorState
from ._floor import estimate_floor_normal as estimate_floor_normal
from ._floor import floor_plane as floor_plane
from ._score import MarkerScore as MarkerScore
from ._score import PoseScore as PoseScore
from ._score import foot_pose_errors as foot_pose_errors
from ._score import score_markers as score_markers
from ._track import TrackedRecording as TrackedRecording
from ._track import track_frame as track_frame
from ._track import track_recording as track_recording
