"""The differentiable leg chain (skeletons, FK, IK, calibration, extrapolation, URDF, BVH, the avatar) and
the project's geometry: `kinematics._geometry` (JAX; its public names are re-exported by `llt_jax`) and
`kinematics.geometry_np` (NumPy, for host-side code). Imports nothing of ours."""

from ._avatar import M_FILE_FROM_OURS as M_FILE_FROM_OURS
from ._avatar import M_UNITY_FROM_OURS as M_UNITY_FROM_OURS
from ._avatar import avatar_bvh_skeleton as avatar_bvh_skeleton
from ._avatar import avatar_local_rotations as avatar_local_rotations
from ._avatar import avatar_world_points as avatar_world_points
from ._avatar import export_avatar_bvh as export_avatar_bvh
from ._avatar import render_stick_figure as render_stick_figure
from ._bvh import BvhClip as BvhClip
from ._bvh import BvhSkeleton as BvhSkeleton
from ._bvh import bvh_forward_kinematics as bvh_forward_kinematics
from ._bvh import bvh_local_poses as bvh_local_poses
from ._bvh import parse_bvh as parse_bvh
from ._bvh import read_bvh as read_bvh
from ._bvh_write import format_bvh as format_bvh
from ._bvh_write import write_bvh as write_bvh
from ._calibrate import Calibration as Calibration
from ._calibrate import calibrate_body as calibrate_body
from ._calibrate import prior_weights as prior_weights
from ._extrapolate import ExtrapolationState as ExtrapolationState
from ._extrapolate import extrapolate_feet as extrapolate_feet
from ._extrapolate import extrapolate_step as extrapolate_step
from ._extrapolate import init_extrapolation as init_extrapolation
from ._fk import foot_poses as foot_poses
from ._fk import forward_kinematics as forward_kinematics
from ._fk import link_rotations_translations as link_rotations_translations
from ._ik import analytic_ik as analytic_ik
from ._ik import pose_error as pose_error
from ._ik import solve_ik as solve_ik
from ._skeleton import LEG_JOINTS as LEG_JOINTS
from ._skeleton import BodyDims as BodyDims
from ._skeleton import LegGeometry as LegGeometry
from ._skeleton import Skeleton as Skeleton
from ._skeleton import leg_geometry as leg_geometry
from ._skeleton import sample_angles as sample_angles
from ._skeleton import skeleton_from_subject as skeleton_from_subject
from ._skeleton import template_skeleton as template_skeleton
from ._skeleton import with_leg_geometry as with_leg_geometry
from ._urdf import skeleton_from_chain as skeleton_from_chain
from ._urdf import skeleton_from_mjcf as skeleton_from_mjcf
from ._urdf import skeleton_from_urdf as skeleton_from_urdf
from ._urdf import skeleton_to_urdf as skeleton_to_urdf
from ._urdf import template_urdf_path as template_urdf_path
from .geometry_np import euler_from_matrix as euler_from_matrix
from .geometry_np import matrix_from_euler as matrix_from_euler
