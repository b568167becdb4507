"""The differentiable leg chain: skeletons, FK, IK, calibration, URDF, BVH. Imports nothing of ours."""

from ._bvh import BvhClip as BvhClip
from ._bvh import BvhSkeleton as BvhSkeleton
from ._bvh import bvh_forward_kinematics as bvh_forward_kinematics
from ._bvh import bvh_local_poses as bvh_local_poses
from ._bvh import euler_from_matrix as euler_from_matrix
from ._bvh import format_bvh as format_bvh
from ._bvh import matrix_from_euler as matrix_from_euler
from ._bvh import parse_bvh as parse_bvh
from ._bvh import read_bvh as read_bvh
from ._bvh import write_bvh as write_bvh
