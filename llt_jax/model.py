"""The Lower Limb Transformer, public: its config and module, initialising, applying and loading it
(code in `llt_jax._model`; `llt_jax` keeps `LLTConfig`, `LowerLimbTransformer`, `init_model` and
`load_model` at its top level too)."""

from ._model import DEFAULT_CHECKPOINT as DEFAULT_CHECKPOINT
from ._model import DIFFERENCE_SCALE as DIFFERENCE_SCALE
from ._model import IMU_CHECKPOINT as IMU_CHECKPOINT
from ._model import N_FEATURES as N_FEATURES
from ._model import LLTConfig as LLTConfig
from ._model import LowerLimbTransformer as LowerLimbTransformer
from ._model import ModelInputs as ModelInputs
from ._model import apply_for as apply_for
from ._model import count_params as count_params
from ._model import init_model as init_model
from ._model import load_model as load_model
