"""The evaluation figures, public: the segment codes and their names, the perceptual tolerances and
the paper's anchors, the per-class, trajectory and avatar metrics (code in `llt_jax._metrics`)."""

from ._metrics import CLASSES as CLASSES
from ._metrics import MIN_ANGULAR_RADPS as MIN_ANGULAR_RADPS
from ._metrics import MIN_SPEED_MPS as MIN_SPEED_MPS
from ._metrics import MIN_STANCE_S as MIN_STANCE_S
from ._metrics import OTHER as OTHER
from ._metrics import PAPER as PAPER
from ._metrics import SEGMENT_NAMES as SEGMENT_NAMES
from ._metrics import STANCE_HEIGHT_M as STANCE_HEIGHT_M
from ._metrics import STANCE_SPEED_MPS as STANCE_SPEED_MPS
from ._metrics import STAND as STAND
from ._metrics import STRAIGHT as STRAIGHT
from ._metrics import TOLERANCE_ANGULAR as TOLERANCE_ANGULAR
from ._metrics import TOLERANCE_LINEAR as TOLERANCE_LINEAR
from ._metrics import TURN_LEFT as TURN_LEFT
from ._metrics import TURN_RIGHT as TURN_RIGHT
from ._metrics import avatar_metrics as avatar_metrics
from ._metrics import class_metrics as class_metrics
from ._metrics import combine_avatar as combine_avatar
from ._metrics import combine_trajectories as combine_trajectories
from ._metrics import trajectory_metrics as trajectory_metrics
from ._metrics import true_stances as true_stances
from ._trajectory import integrate_labels_np as integrate_labels_np
