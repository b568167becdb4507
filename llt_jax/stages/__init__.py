"""The tracker's stages: each an `(init, update)` pair over its own state (`_base`), composed by
`llt_jax.Tracker` (one step per frame, or a whole recording at once with `llt_jax.track_batch`).

| stage | module | reads -> writes |
|---|---|---|
| `Clock` | `_clock` | time -> index, dt |
| `Floor` | `_fits` | floor_normal_camera -> normal |
| `ImuFusion` (with an IMU) | `_imu` | imu_samples, imu_mask, dt -> imu, imu_summary, normal |
| `FootFits` | `_fits` | markers, marker_visible, normal -> features, visible, fit_kind, T_camera_foot |
| `Window` (features; the IMU summary for a model with IMU inputs) | `_window` | features -> window |
| `Llt` | `_llt` | window (imu_window) -> labels, omega |
| `ImuHeading` (with an IMU) | `_imu` | imu, omega -> omega, heading |
| `Trunk` | `_trunk` | dt, labels, omega, normal (heading) -> position, yaw, T_world_waist |
| `Extrapolate` | `_legs` | T_camera_foot, visible, time -> targets, seen |
| `PlantFeet` (planted feet) | `_legs` | targets, visible, time, T_world_waist -> targets, contact |
| `LegIk` | `_legs` | targets -> q |

A new stage is one module: a `@stage` dataclass subclassing `Stage` (or `Stateless`), inserted with
`Tracker.insert` (docs/architecture.md, "To change X").
"""

from ._base import Signals as Signals
from ._base import Stage as Stage
from ._base import Stateless as Stateless
from ._base import run_batch as run_batch
from ._base import run_step as run_step
from ._base import stage as stage
from ._base import static as static
from ._clock import Clock as Clock
from ._fits import Floor as Floor
from ._fits import FootFits as FootFits
from ._imu import ImuFusion as ImuFusion
from ._imu import ImuHeading as ImuHeading
from ._legs import Extrapolate as Extrapolate
from ._legs import LegIk as LegIk
from ._legs import PlantFeet as PlantFeet
from ._llt import Llt as Llt
from ._trunk import Trunk as Trunk
from ._window import NEAREST_SLOT as NEAREST_SLOT
from ._window import Window as Window
from ._window import WindowSeq as WindowSeq
from ._window import resampling as resampling
from ._window import slot_rule as slot_rule
