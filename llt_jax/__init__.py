"""llt-jax: the paper's method as pure JAX.

Markers on the shoes -> foot poses (`fit_feet`) -> features -> Lower Limb Transformer -> egocentric
velocity and turn -> integrated trunk trajectory. Batching: geometry broadcasts over leading axes.
The camera model and the marker layout are host-side NumPy descriptions shared by every stage.

The top level holds what a user of the method needs; the rest is grouped in namespaces: `llt_jax.camera`
(rig, mount, intrinsics, projection), `llt_jax.markers` (the layout, its colours and indices),
`llt_jax.metrics` (the evaluation figures), `llt_jax.model` (the LLT), `llt_jax.imu` (IMU packing and
fusion), `llt_jax.stages` (the tracker's stages); the geometry is `kinematics.geometry`. Six namespaces
load on first use: `llt_jax.vision` (OpenCV front end), `llt_jax.recording` (RGB-D recordings, RealSense),
`llt_jax.checkpoint` (Orbax checkpoint I/O), `llt_jax.outputs` (the VR outputs: VMC, VRChat,
VirtualMotionTracker, JSON over UDP and WebSocket), `llt_jax.session` (the session format) and
`llt_jax.live` (the live runtime: source -> calibration -> streaming tracker -> sinks).
"""

from . import camera as camera
from . import imu as imu
from . import markers as markers
from . import metrics as metrics
from . import model as model
from . import stages as stages
from ._batch import track_batch as track_batch
from ._build import make_tracker as make_tracker
from ._cache import enable_compilation_cache as enable_compilation_cache
from ._camera import DEFAULT_MOUNT as DEFAULT_MOUNT
from ._camera import CameraRig as CameraRig
from ._camera import Mount as Mount
from ._imu import MAX_IMU_SAMPLES as MAX_IMU_SAMPLES
from ._imu import ImuPacker as ImuPacker
from ._imu import pack_session_imu as pack_session_imu
from ._markers import DEFAULT_LAYOUT as DEFAULT_LAYOUT
from ._markers import MarkerLayout as MarkerLayout
from ._markers import shoe_template as shoe_template
from ._metrics import avatar_metrics as avatar_metrics
from ._metrics import class_metrics as class_metrics
from ._metrics import combine_avatar as combine_avatar
from ._metrics import combine_trajectories as combine_trajectories
from ._metrics import trajectory_metrics as trajectory_metrics
from ._model import LLTConfig as LLTConfig
from ._model import LowerLimbTransformer as LowerLimbTransformer
from ._model import ModelInputs as ModelInputs
from ._model import init_model as init_model
from ._model import load_model as load_model
from ._procrustes import FootFit as FootFit
from ._procrustes import TemplateCalibration as TemplateCalibration
from ._procrustes import calibrate_template as calibrate_template
from ._procrustes import calibrate_template_walking as calibrate_template_walking
from ._procrustes import features_from_fit as features_from_fit
from ._procrustes import fit_feet as fit_feet
from ._streaming import StreamingTracker as StreamingTracker
from ._tracker import Tracker as Tracker
from ._tracker import TrackerFrame as TrackerFrame
from ._tracker import TrackerState as TrackerState
from ._tracker import init_state as init_state
from ._tracker import tracker_step as tracker_step
from ._trajectory import integrate_labels as integrate_labels
from ._trajectory import integrate_labels_np as integrate_labels_np
from ._trajectory import integrate_path as integrate_path
from ._trajectory import labels_from_trajectory as labels_from_trajectory
from ._trajectory import smooth_heading as smooth_heading
from .stages import resampling as resampling
from .stages import slot_rule as slot_rule

__version__ = "0.1.0"

# The OpenCV front end, the recording readers, the checkpoint I/O, the VR outputs, the session format and
# the live runtime load on first use, so that `import llt_jax` loads no OpenCV, RealSense, Orbax,
# python-osc or websockets: `llt_jax.vision.track_frame`, `llt_jax.recording.open_recording`,
# `llt_jax.checkpoint.restore_params`, `llt_jax.outputs.open_outputs`, `llt_jax.session.load_session`,
# `llt_jax.live.LiveRun`, and the recording names below as `llt_jax.Frame` etc.
_LAZY_MODULES = ("vision", "recording", "checkpoint", "outputs", "session", "live")
_LAZY_NAMES = {
    "Frame": "recording",
    "FrameSource": "recording",
    "ImuSamples": "recording",
    "RecordingWriter": "recording",
    "open_recording": "recording",
    "write_recording": "recording",
}


def __getattr__(name: str):
    import importlib

    if name in _LAZY_MODULES:
        return importlib.import_module(f".{name}", __name__)
    if name in _LAZY_NAMES:
        return getattr(importlib.import_module(f".{_LAZY_NAMES[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY_MODULES, *_LAZY_NAMES})
