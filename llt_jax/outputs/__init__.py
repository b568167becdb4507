"""The tracker's live outputs: each frame to VR and game engines (OSC) and as a JSON line (UDP, WebSocket).

    outputs = open_outputs(["vmc://127.0.0.1", "vrchat://192.168.1.20"], skeleton)
    for i, out in enumerate(frames):  # llt_jax.TrackerFrame of numpy arrays, one per camera frame
        outputs.send(i, out)
    outputs.close()
    print("\\n".join(outputs.summary()))

| URL | what goes out | module |
|---|---|---|
| `vmc://HOST[:PORT]` (39539) | the VMC protocol as a Performer: root, hips and leg bones, one OSC bundle per frame | `_vmc` |
| `vrchat://HOST[:PORT]` (9000) | VRChat's OSC trackers: hip, feet (knees: `?knees=1`), head for alignment | `_vrchat` |
| `vmt://HOST[:PORT]` (39570) | VirtualMotionTracker's `/VMT/Room/Unity`: hip and feet as SteamVR trackers | `_vmt` |
| `udp://HOST:PORT` | the JSON line (schema `llt-jax/avatar/1`), one datagram per frame | `_udp` |
| `ws://HOST:PORT` | the same JSON line to every client of a WebSocket server hosted on HOST:PORT | `_ws` |

The OSC outputs share one conversion to Unity's frame (`_unity`) and one pose of the frame (`_pose`).
Sending never raises for a receiver that is not there: each output counts frames sent and refused.
"""

from ._outputs import OutputCount as OutputCount
from ._outputs import Outputs as Outputs
from ._outputs import open_outputs as open_outputs
from ._pose import DEFAULT_HEAD_OFFSET as DEFAULT_HEAD_OFFSET
from ._pose import TRACKERS as TRACKERS
from ._pose import VMC_BONES as VMC_BONES
from ._pose import LegChain as LegChain
from ._pose import UnityPose as UnityPose
from ._pose import unity_pose as unity_pose
from ._udp import SCHEMA as SCHEMA
from ._udp import frame_message as frame_message
from ._udp import json_line as json_line
from ._unity import unity_euler_degrees as unity_euler_degrees
from ._unity import unity_position as unity_position
from ._unity import unity_quaternion_xyzw as unity_quaternion_xyzw
from ._unity import unity_rotation as unity_rotation
from ._url import DEFAULT_PORTS as DEFAULT_PORTS
from ._url import OPTIONS as OPTIONS
from ._url import URL_FORMS as URL_FORMS
from ._url import OutputUrl as OutputUrl
from ._url import parse_output_url as parse_output_url
