"""The camera model, public: a pinhole depth camera rigid on the waist (`CameraRig`), where it sits
(`Mount`, `DEFAULT_MOUNT`, `mount_transform`), its intrinsics and projection. The code and its
conventions are in `llt_jax._camera`; `llt_jax` keeps `CameraRig`, `Mount` and `DEFAULT_MOUNT` at its top
level too."""

from ._camera import CAMERA_FPS as CAMERA_FPS
from ._camera import D455_FOV_DEG as D455_FOV_DEG
from ._camera import DEFAULT_MOUNT as DEFAULT_MOUNT
from ._camera import PORTRAIT_ROLL_DEG as PORTRAIT_ROLL_DEG
from ._camera import CameraRig as CameraRig
from ._camera import Intrinsics as Intrinsics
from ._camera import Mount as Mount
from ._camera import check_intrinsics as check_intrinsics
from ._camera import intrinsics_from_fov as intrinsics_from_fov
from ._camera import mount_transform as mount_transform
from ._camera import project as project
from ._camera import unproject as unproject
