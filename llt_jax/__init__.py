"""llt-jax: the paper's method as pure JAX.

Markers on the shoes -> foot poses (`fit_feet`) -> features -> Lower Limb Transformer -> egocentric
velocity and turn -> integrated trunk trajectory. Batching: geometry broadcasts over leading axes.
"""

from . import vision as vision  # the OpenCV front end (numpy at this boundary)
from ._camera import DEFAULT_MOUNT as DEFAULT_MOUNT
from ._camera import PORTRAIT_ROLL_DEG as PORTRAIT_ROLL_DEG
from ._camera import CameraRig as CameraRig
from ._camera import Mount as Mount
from ._camera import mount_transform as mount_transform
from ._camera import project as project
from ._camera import unproject as unproject
from ._markers import DEFAULT_COLOURS as DEFAULT_COLOURS
from ._markers import DEFAULT_LAYOUT as DEFAULT_LAYOUT
from ._markers import HEEL as HEEL
from ._markers import LATERAL as LATERAL
from ._markers import TOE as TOE
from ._markers import MarkerColour as MarkerColour
from ._markers import MarkerLayout as MarkerLayout
from ._markers import marker_normals as marker_normals
from ._markers import shoe_template as shoe_template
from ._metrics import class_metrics as class_metrics
from ._metrics import combine_trajectories as combine_trajectories
from ._metrics import trajectory_metrics as trajectory_metrics
from ._model import LLTConfig as LLTConfig
from ._model import LowerLimbTransformer as LowerLimbTransformer
from ._model import init_model as init_model
from ._model import load_model as load_model
from ._numerics import safe_arctan2 as safe_arctan2
from ._numerics import safe_div as safe_div
from ._numerics import safe_norm as safe_norm
from ._numerics import safe_normalize as safe_normalize
from ._numerics import wrap_angle as wrap_angle
from ._procrustes import FootFit as FootFit
from ._procrustes import TemplateCalibration as TemplateCalibration
from ._procrustes import calibrate_template as calibrate_template
from ._procrustes import features_from_fit as features_from_fit
from ._procrustes import fit_feet as fit_feet
from ._recording import Frame as Frame
from ._recording import FrameSource as FrameSource
from ._recording import RecordingWriter as RecordingWriter
from ._recording import open_recording as open_recording
from ._recording import write_recording as write_recording
from ._rotations import floor_frame as floor_frame
from ._rotations import invert_transform as invert_transform
from ._rotations import make_transform as make_transform
from ._rotations import matrix_from_rot6d as matrix_from_rot6d
from ._rotations import planar_pose as planar_pose
from ._rotations import rot6d_from_matrix as rot6d_from_matrix
from ._rotations import rot_2d as rot_2d
from ._rotations import rot_z as rot_z
from ._rotations import rotation_angle as rotation_angle
from ._rotations import rotation_between as rotation_between
from ._rotations import se2_from_xy_yaw as se2_from_xy_yaw
from ._rotations import so3_exp as so3_exp
from ._rotations import transform_points as transform_points
from ._rotations import yaw_of as yaw_of
from ._tracker import StreamingTracker as StreamingTracker
from ._tracker import Tracker as Tracker
from ._tracker import TrackerFrame as TrackerFrame
from ._tracker import TrackerState as TrackerState
from ._tracker import init_state as init_state
from ._tracker import make_tracker as make_tracker
from ._tracker import track_batch as track_batch
from ._tracker import tracker_step as tracker_step
from ._trajectory import integrate_labels as integrate_labels
from ._trajectory import labels_from_trajectory as labels_from_trajectory
from ._trajectory import smooth_heading as smooth_heading

__version__ = "0.1.0"
