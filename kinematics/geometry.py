"""The project's JAX geometry, public: safe numerics, rotations, rigid transforms, the 6D representation, yaw
about the floor, and the structure-of-arrays helpers of the marker fits (`kinematics._geometry` holds the
code and its conventions: every function broadcasts over leading axes; `T_a_b` maps frame b to frame a).
The NumPy twin for host-side code is `kinematics.geometry_np`."""

from ._geometry import axis_angle_matrix as axis_angle_matrix
from ._geometry import floor_frame as floor_frame
from ._geometry import invert_transform as invert_transform
from ._geometry import make_transform as make_transform
from ._geometry import matrix_from_rot6d as matrix_from_rot6d
from ._geometry import matvec3 as matvec3
from ._geometry import planar_pose as planar_pose
from ._geometry import rot6d_from_matrix as rot6d_from_matrix
from ._geometry import rot_x as rot_x
from ._geometry import rot_y as rot_y
from ._geometry import rot_z as rot_z
from ._geometry import safe_arctan2 as safe_arctan2
from ._geometry import safe_div as safe_div
from ._geometry import safe_norm as safe_norm
from ._geometry import safe_normalize as safe_normalize
from ._geometry import skew as skew
from ._geometry import so3_exp as so3_exp
from ._geometry import so3_log as so3_log
from ._geometry import soa_cross as soa_cross
from ._geometry import soa_dot as soa_dot
from ._geometry import soa_floor_axes as soa_floor_axes
from ._geometry import soa_matrix_from_quat as soa_matrix_from_quat
from ._geometry import soa_matTvec as soa_matTvec
from ._geometry import soa_matvec as soa_matvec
from ._geometry import soa_normalize as soa_normalize
from ._geometry import soa_scale as soa_scale
from ._geometry import soa_sub as soa_sub
from ._geometry import wrap_angle as wrap_angle
from ._geometry import yaw_of as yaw_of
