"""`open_outputs`: every output URL of a run behind one `send(frame_index, out)`, each opened by its
registered protocol (`_registry`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

from kinematics import Skeleton

from ._json_line import json_line
from ._pose import DEFAULT_HEAD_OFFSET, LegChain, UnityPose, unity_pose
from ._registry import Output, OutputSettings, lookup
from ._url import OutputUrl, parse_output_url


class OutputCount(NamedTuple):
    """What one output sent: frames that went out and frames the network (or a slow client) refused."""

    url: str
    sent: int
    refused: int


class OutputFrame:
    """One tracker frame as every output's `send` gets it, with what the outputs send computed once, on
    first use: `index` (the frame's index in the run), `out` (the `llt_jax.TrackerFrame` of numpy arrays),
    `json_line` (`_json_line.json_line`), `pose` (its `UnityPose`; only for outputs that declare
    `needs_pose`) and `pose_with_head(head_offset)`."""

    def __init__(self, index: int, out, outputs: Outputs):
        self.index = index
        self.out = out
        self._outputs = outputs
        self._line: bytes | None = None
        self._poses: dict[tuple[float, ...], UnityPose] = {}

    @property
    def json_line(self) -> bytes:
        if self._line is None:
            self._line = json_line(self.index, self.out, self._outputs.joint_names)
        return self._line

    def pose_with_head(self, head_offset) -> UnityPose:
        key = tuple(float(v) for v in head_offset)
        pose = self._poses.get(key)
        if pose is None:
            pose = self._poses[key] = unity_pose(self.out, self._outputs.chain, key)
        return pose

    @property
    def pose(self) -> UnityPose:
        return self.pose_with_head(self._outputs.head_offset)


class Outputs:
    """The open outputs of a run (from `open_outputs`). `send` each tracker frame; `close` at the end
    (or use it as a context manager); `counts()` / `summary()` for what went out."""

    def __init__(self, outputs: Sequence[Output], skeleton: Skeleton, head_offset=DEFAULT_HEAD_OFFSET):
        self.outputs = tuple(outputs)
        self.joint_names = tuple(skeleton.joint_names)
        self.head_offset = tuple(float(v) for v in head_offset)
        self.chain = LegChain(skeleton) if any(o.needs_pose for o in self.outputs) else None
        self.frames = 0
        self.closed = False

    def send(self, frame_index: int, out) -> None:
        """Send one frame to every output. `out`: one `llt_jax.TrackerFrame` of numpy arrays (no time
        axis, e.g. `jax.device_get` of `StreamingTracker.push_markers`'s result); `frame_index`: its
        index in the run (the JSON line's `frame`). Never raises for a receiver that is not there."""
        if self.closed:
            raise ValueError("these outputs are closed")
        frame = OutputFrame(frame_index, out, self)
        for output in self.outputs:
            output.send(frame)
        self.frames += 1

    def counts(self) -> list[OutputCount]:
        """Per output URL, in the order given: frames sent and refused so far."""
        return [OutputCount(o.url, o.sent, o.refused) for o in self.outputs]

    def summary(self) -> list[str]:
        """One line per output for the commands to print, e.g. `sent 270 frames to vmc://127.0.0.1:39539`."""
        return [o.describe() for o in self.outputs]

    def close(self) -> None:
        """Close every output (VMT first disables its trackers; the WebSocket server closes its
        connections). Safe to call twice."""
        if self.closed:
            return
        self.closed = True
        errors = []
        for output in self.outputs:  # each one, whatever another raises (VMT must disable its trackers)
            try:
                output.close()
            except Exception as err:  # noqa: BLE001 - the first is raised once all are closed
                errors.append(err)
        if errors:
            raise errors[0]

    def __enter__(self) -> Outputs:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_outputs(
    urls: str | Sequence[str],
    skeleton: Skeleton,
    *,
    argument: str = "--stream",
    knees: bool = False,
    head: bool = True,
    head_offset: tuple[float, float, float] = DEFAULT_HEAD_OFFSET,
    vmt_index: int = 0,
    vmt_mode: int = 1,
) -> Outputs:
    """Open one output per URL, each by its registered protocol (`protocols()`: `vmc://`, `vrchat://`,
    `vmt://`, `udp://`, `ws://` and any registered since; README, "Legs in VRChat / Unity / SteamVR"); all
    URLs are parsed before any opens.

    Args:
      urls: output URLs; each may carry its own options (`vrchat://127.0.0.1?knees=1`), which override
        the keyword defaults below.
      skeleton: the subject's leg chain (`training.data.session.session_skeleton(session)`): joint names
        for the JSON line, bone chain for VMC, knees for VRChat.
      argument: the command-line flag named in error messages.
      knees: VRChat: also send the knees as trackers 4 and 5.
      head: VRChat: send the head (for VRChat to align its space with the tracker's).
      head_offset: metres from the waist to the head in the waist's heading frame (x forward, y left, z up).
      vmt_index: VMT: the hip's tracker index (the feet take the next two).
      vmt_mode: VMT: 1 = tracker, 7 = tracker in VIVE Tracker compatible mode.
      (These and `argument` are the `OutputSettings` that every protocol's `open` gets.)

    Raises:
      ValueError (one line, naming `argument` and the URL): an unknown scheme, a bad host or port, an
      unknown or bad option, a host that does not resolve, a WebSocket port already in use.
    """
    if isinstance(urls, str):
        urls = [urls]
    parsed: list[OutputUrl] = [parse_output_url(u, argument) for u in urls]
    if not parsed:
        raise ValueError(f"{argument}: no output URL given")
    settings = OutputSettings(argument, knees, head, tuple(head_offset), vmt_index, vmt_mode)
    opened = []
    try:
        for url in parsed:
            protocol = lookup(url.scheme)
            if protocol is None:  # unregistered since it was parsed
                raise ValueError(f"{argument} {url.text!r}: {url.scheme}:// is no longer registered")
            opened.append(protocol.open(url, settings))
        return Outputs(opened, skeleton, head_offset)
    except BaseException:
        for output in opened:
            output.close()
        raise
