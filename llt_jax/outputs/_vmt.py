"""`vmt://HOST[:PORT]` (default 39570): SteamVR trackers through VirtualMotionTracker (VMT).

VMT (https://gpsnmeajp.github.io/VirtualMotionTrackerDocument/api) is an OpenVR driver that takes
virtual tracker poses over OSC. Each frame sends three OSC messages, one per tracker:

    /VMT/Room/Unity  (int) index, (int) enable, (float) timeoffset, (float) x, y, z, (float) qx, qy, qz, qw

type tags `iiffffffff`: index = `index` (hip), `index + 1` (left foot), `index + 2` (right foot), with
VMT's index range 0-57; enable = `mode`: 1 = tracker (default), 7 = tracker in VIVE Tracker compatible
mode (VMT applies the kind only when the tracker first appears after SteamVR starts); timeoffset 0;
position in metres and the rotation quaternion in Unity's axes (left-handed, Y up), in VMT's room space
(the SteamVR play area as set with VMT Manager's "Set Room Matrix"). The poses are those of the VRChat
output's trackers 1-3 (`_pose`: the belt and the ankles). Closing the output sends enable = 0 for the
three (VMT's "disable"), so that SteamVR drops the trackers rather than freezing them.
"""

from __future__ import annotations

from ._osc import OscAddress, OscSenderOutput
from ._pose import TRACKERS
from ._registry import OutputSettings, Protocol, register
from ._udp_socket import UdpSender
from ._url import OutputUrl, int_option

TRACKER_MODES = (1, 7)
"""The VMT enable values for trackers: 1 = tracker, 7 = tracker (VIVE Tracker compatible)."""
DISABLE = 0
ADDRESS = "/VMT/Room/Unity"
TYPE_TAGS = "iiffffffff"


class VmtOutput(OscSenderOutput):
    """VirtualMotionTracker trackers (module docstring). `index`, `mode`: defaults for the URL's options."""

    needs_pose = True

    def __init__(self, url: OutputUrl, argument: str = "--stream", *, index: int = 0, mode: int = 1):
        self.first = int_option(url, "index", index, range(0, 56), argument)
        self.mode = int_option(url, "mode", mode, TRACKER_MODES, argument)
        super().__init__(url.text, UdpSender(url, argument))
        self.indices = [self.first + i for i in range(3)]
        # (the tracker's address with its index, enable = mode and timeoffset 0, index into
        # UnityPose.tracker_*)
        self.trackers = [
            (OscAddress(ADDRESS, TYPE_TAGS, [index, self.mode, 0.0]), TRACKERS.index(name))
            for index, name in zip(self.indices, ("hip", "left_foot", "right_foot"), strict=True)
        ]

    def send(self, frame) -> None:
        pose = frame.pose
        positions = pose.tracker_positions.tolist()
        quaternions = pose.tracker_quaternions.tolist()
        self._send_all([tracker.dgram(positions[k] + quaternions[k]) for tracker, k in self.trackers])

    def close(self) -> None:
        for index in self.indices:
            disable = [index, DISABLE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
            self.sender.send(OscAddress(ADDRESS, TYPE_TAGS, disable).dgram())
        super().close()


def _open(url: OutputUrl, settings: OutputSettings) -> VmtOutput:
    return VmtOutput(url, settings.argument, index=settings.vmt_index, mode=settings.vmt_mode)


PROTOCOL = register(
    Protocol(
        scheme="vmt",
        default_port=39570,
        help="SteamVR trackers through VirtualMotionTracker: hip and feet, disabled on closing",
        open=_open,
        options={
            "index": "N: the first of the three tracker indices, hip, left foot, right foot: 0 to 55 "
            "(default 0)",
            "mode": "1|7: VMT's enable value, 1 tracker or 7 tracker in VIVE Tracker compatible mode "
            "(default 1)",
        },
    )
)
