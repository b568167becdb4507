"""`vrchat://HOST[:PORT]` (default 9000): VRChat's OSC trackers (https://docs.vrchat.com/docs/osc-trackers).

OSC addresses, one OSC message each, every frame; each takes three floats (OSC type tags `fff`):

| address | tracker | values |
|---|---|---|
| `/tracking/trackers/1/position`, `/rotation` | hip (the belt: the waist frame) | |
| `/tracking/trackers/2/position`, `/rotation` | left foot (the ankle joint) | |
| `/tracking/trackers/3/position`, `/rotation` | right foot | |
| `/tracking/trackers/4/position`, `/rotation` | left knee (`?knees=1` only) | |
| `/tracking/trackers/5/position`, `/rotation` | right knee (`?knees=1` only) | |
| `/tracking/trackers/head/position`, `/rotation` | head: the waist plus `head_offset` in its heading frame, looking level (`?head=0` leaves it out) | |

Positions: X, Y, Z in metres in Unity's space (left-handed, +Y up, +Z forward = our initial heading,
+X right). Rotations: Euler angles X, Y, Z in degrees, applied as Unity does (about Z, then X, then Y).
The indices carry no role: VRChat assigns each tracker to a body part when the user calibrates full-body
tracking. VRChat uses the head pose only to align this tracking space with its own (where the headset
is): the tracker's drifting world is then pinned to the user's real head, position and heading.
"""

from __future__ import annotations

from ._osc import OscAddress, OscSenderOutput
from ._pose import DEFAULT_HEAD_OFFSET, TRACKERS
from ._registry import OutputSettings, Protocol, register
from ._udp_socket import UdpSender
from ._url import OutputUrl, flag_option, vector_option


class VrchatOutput(OscSenderOutput):
    """VRChat's OSC trackers (module docstring). `knees`, `head`, `head_offset`: the defaults for the
    URL's options of the same names."""

    needs_pose = True

    def __init__(
        self,
        url: OutputUrl,
        argument: str = "--stream",
        *,
        knees: bool = False,
        head: bool = True,
        head_offset: tuple[float, float, float] = DEFAULT_HEAD_OFFSET,
    ):
        knees = flag_option(url, "knees", knees, argument)
        self.head = flag_option(url, "head", head, argument)
        self.head_offset = vector_option(url, "head_offset", tuple(head_offset), argument)
        super().__init__(url.text, UdpSender(url, argument))
        # (address stem, tracker in UnityPose.tracker_*)
        trackers = [("1", "hip"), ("2", "left_foot"), ("3", "right_foot")]
        if knees:
            trackers += [("4", "left_knee"), ("5", "right_knee")]
        if self.head:
            trackers += [("head", "head")]
        # (position address, rotation address, index into UnityPose.tracker_*)
        self.trackers = [
            (
                OscAddress(f"/tracking/trackers/{stem}/position", "fff"),
                OscAddress(f"/tracking/trackers/{stem}/rotation", "fff"),
                TRACKERS.index(name),
            )
            for stem, name in trackers
        ]

    def send(self, frame) -> None:
        pose = frame.pose_with_head(self.head_offset)
        positions = pose.tracker_positions.tolist()
        angles = pose.tracker_euler_degrees.tolist()
        datagrams = []
        for position, rotation, k in self.trackers:
            datagrams.append(position.dgram(positions[k]))
            datagrams.append(rotation.dgram(angles[k]))
        self._send_all(datagrams)


def _open(url: OutputUrl, settings: OutputSettings) -> VrchatOutput:
    return VrchatOutput(
        url, settings.argument, knees=settings.knees, head=settings.head, head_offset=settings.head_offset
    )


PROTOCOL = register(
    Protocol(
        scheme="vrchat",
        default_port=9000,
        help="VRChat's OSC trackers: hip, feet, optionally the knees, and the head for aligning the spaces",
        open=_open,
        options={
            "knees": "0|1: also send the knees as trackers 4 and 5, left and right (default 0)",
            "head": "0|1: send /tracking/trackers/head for VRChat to align the spaces (default 1)",
            "head_offset": "X,Y,Z: the head in metres from the waist in its heading frame, x forward, "
            "y left, z up",
        },
    )
)
