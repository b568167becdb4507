"""`vmc://HOST[:PORT]` (default 39539): the VMC protocol as a Performer, to a Marionette.

The VMC protocol (https://protocol.vmc.info/, "Marionette" specification: what a Performer sends) is OSC
over UDP. Each frame is ONE OSC bundle (time tag "immediately") holding, in this order:

| address | OSC type tags | arguments |
|---|---|---|
| `/VMC/Ext/Root/Pos` | `sfffffff` | `"root"`, position x, y, z, rotation x, y, z, w (v2.0 form) |
| `/VMC/Ext/Bone/Pos` (x 9) | `sfffffff` | bone name, local position x, y, z, local rotation x, y, z, w |
| `/VMC/Ext/OK` | `iiii` | loaded = 1, calibration state = 3 (calibrated), calibration mode = 0 (normal), tracking status (1 while a foot is seen, else 0) (v2.7 form) |
| `/VMC/Ext/T` | `f` | the tracker's time, seconds |

Bones are Unity `HumanBodyBones` names: Hips, LeftUpperLeg, RightUpperLeg, LeftLowerLeg, RightLowerLeg,
LeftFoot, RightFoot, LeftToes, RightToes, with local poses in Unity's axes where the identity is the
normalized T-pose of a VRM model (`_pose`: what each bone is, and the Toes without a toe joint). Metres;
the receiver applies positions only where it is told to (EVMC4U: "Bone Position Synchronize"), and then
the avatar's legs take the tracked subject's lengths.
"""

from __future__ import annotations

from ._osc import OscAddress, OscSenderOutput, bundle_dgram
from ._pose import VMC_BONES
from ._registry import OutputSettings, Protocol, register
from ._udp_socket import UdpSender
from ._url import OutputUrl

CALIBRATED = 3
"""VMC's calibration state "Calibrated" (0 uncalibrated, 1 waiting, 2 calibrating)."""
NORMAL_MODE = 0
"""VMC's calibration mode "normal" (1 and 2 are the MR modes)."""

_ROOT = OscAddress("/VMC/Ext/Root/Pos", "sfffffff", ["root"])
_BONES = [OscAddress("/VMC/Ext/Bone/Pos", "sfffffff", [name]) for name in VMC_BONES]
# /VMC/Ext/OK takes no value of the frame but whether a foot is seen: both messages, encoded once
_OK = [
    OscAddress("/VMC/Ext/OK", "iiii", [1, CALIBRATED, NORMAL_MODE, tracking]).dgram() for tracking in (0, 1)
]
_TIME = OscAddress("/VMC/Ext/T", "f")


class VmcOutput(OscSenderOutput):
    """The VMC Performer stream (module docstring)."""

    needs_pose = True

    def __init__(self, url: OutputUrl, argument: str = "--stream"):
        super().__init__(url.text, UdpSender(url, argument))

    def send(self, frame) -> None:
        pose = frame.pose
        messages = [_ROOT.dgram(pose.root_position.tolist() + pose.root_quaternion.tolist())]
        for bone, p, q in zip(
            _BONES, pose.bone_positions.tolist(), pose.bone_quaternions.tolist(), strict=True
        ):
            messages.append(bone.dgram(p + q))
        messages.append(_OK[bool(pose.feet_seen.any())])
        messages.append(_TIME.dgram([pose.time]))
        self._send_all([bundle_dgram(messages)])


def _open(url: OutputUrl, settings: OutputSettings) -> VmcOutput:
    return VmcOutput(url, settings.argument)


PROTOCOL = register(
    Protocol(
        scheme="vmc",
        default_port=39539,
        help="the VMC protocol as a Performer (root, hips, leg bones) to a Marionette such as EVMC4U or "
        "VSeeFace",
        open=_open,
    )
)
