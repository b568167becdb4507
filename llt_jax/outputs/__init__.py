"""The tracker's live outputs: each frame to VR and game engines (OSC) and as a JSON line (UDP, WebSocket).

    outputs = open_outputs(["vmc://127.0.0.1", "vrchat://192.168.1.20"], skeleton)
    for i, out in enumerate(frames):  # llt_jax.TrackerFrame of numpy arrays, one per camera frame
        outputs.send(i, out)
    outputs.close()
    print("\\n".join(outputs.summary()))

Each protocol is one module that declares itself in the registry (`register(Protocol(scheme, default_port,
help, open, options))`); URL parsing, the help of `--stream` (`stream_help`), opening and closing derive
from it, so a new protocol is one file (docs/live.md, "Adding an output protocol"). The built-in ones,
imported below, are `vmc://` (the VMC protocol), `vrchat://` (VRChat's OSC trackers), `vmt://`
(VirtualMotionTracker), `udp://` and `ws://` (the JSON line, schema `SCHEMA`); `protocols()` lists what is
registered. The OSC outputs share one conversion to Unity's frame (`_unity`) and one pose of the frame
(`_pose`). Sending never raises for a receiver that is not there: each output counts frames sent and
refused. Loaded on first use: `import llt_jax` does not import it (nor python-osc or websockets).
"""

# the built-in protocols, each registering itself at import, in the order `--stream` lists them
# isort: off
from . import _vmc, _vrchat, _vmt, _udp, _ws  # noqa: F401

# isort: on
from ._json_line import SCHEMA as SCHEMA
from ._json_line import frame_message as frame_message
from ._json_line import json_line as json_line
from ._outputs import OutputCount as OutputCount
from ._outputs import OutputFrame as OutputFrame
from ._outputs import Outputs as Outputs
from ._outputs import open_outputs as open_outputs
from ._pose import DEFAULT_HEAD_OFFSET as DEFAULT_HEAD_OFFSET
from ._pose import TRACKERS as TRACKERS
from ._pose import VMC_BONES as VMC_BONES
from ._pose import LegChain as LegChain
from ._pose import UnityPose as UnityPose
from ._pose import unity_pose as unity_pose
from ._registry import Output as Output
from ._registry import OutputSettings as OutputSettings
from ._registry import Protocol as Protocol
from ._registry import protocols as protocols
from ._registry import register as register
from ._registry import stream_help as stream_help
from ._registry import unregister as unregister
from ._registry import url_forms as url_forms
from ._udp_socket import UdpSender as UdpSender
from ._unity import unity_euler_degrees as unity_euler_degrees
from ._unity import unity_position as unity_position
from ._unity import unity_quaternion_xyzw as unity_quaternion_xyzw
from ._unity import unity_rotation as unity_rotation
from ._url import OutputUrl as OutputUrl
from ._url import flag_option as flag_option
from ._url import int_option as int_option
from ._url import parse_output_url as parse_output_url
from ._url import vector_option as vector_option
