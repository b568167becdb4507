"""The marker layout, public: where the three markers sit on each shoe, their normals, their colours
(`MarkerLayout.colours`, the one home of the marker colours), the marker indices, the array shapes derived
from the layout (`MARKERS_SHAPE`, `VISIBLE_SHAPE`) and the renderer's shoe.
The code is in `llt_jax._markers`; `llt_jax` keeps `MarkerLayout`, `DEFAULT_LAYOUT` and `shoe_template`
at its top level too."""

from ._markers import DEFAULT_COLOURS as DEFAULT_COLOURS
from ._markers import DEFAULT_LAYOUT as DEFAULT_LAYOUT
from ._markers import FEET as FEET
from ._markers import LATERAL as LATERAL
from ._markers import MARKERS as MARKERS
from ._markers import MARKERS_SHAPE as MARKERS_SHAPE
from ._markers import MEDIAL as MEDIAL
from ._markers import N_FEET as N_FEET
from ._markers import N_MARKERS as N_MARKERS
from ._markers import N_MARKERS_TOTAL as N_MARKERS_TOTAL
from ._markers import TOE as TOE
from ._markers import VISIBLE_SHAPE as VISIBLE_SHAPE
from ._markers import MarkerColour as MarkerColour
from ._markers import MarkerLayout as MarkerLayout
from ._markers import marker_normals as marker_normals
from ._markers import shape_text as shape_text
from ._markers import shoe_shape as shoe_shape
from ._markers import shoe_template as shoe_template
