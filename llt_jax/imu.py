"""The IMU fusion's public names: packing a session's or a recording's IMU samples per frame
(`ImuPacker`, `pack_session_imu`, `MAX_IMU_SAMPLES`) and the causal per-frame fusion (`imu_frames`) the
trainer runs once per session (code in `llt_jax._imu`)."""

from ._imu import MAX_IMU_SAMPLES as MAX_IMU_SAMPLES
from ._imu import N_IMU as N_IMU
from ._imu import ImuPacker as ImuPacker
from ._imu import check_samples as check_samples
from ._imu import imu_frames as imu_frames
from ._imu import imu_lever as imu_lever
from ._imu import pack_session_imu as pack_session_imu
