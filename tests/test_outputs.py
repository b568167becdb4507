"""The outputs' registry and URLs (`llt_jax.outputs`): a protocol registered from here, URL errors, the
JSON line over UDP and WebSocket received by real servers on loopback, refusals counted, a slow WebSocket
client, and `llt track --stream` to every built-in protocol at once (the OSC protocols' own tests:
test_outputs_osc.py).

The poses are checked against the tracker's output converted independently of the package's conversion
(`output_reference`: the basis change written out, rotations through scipy)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from loopback import OscReceiver, UdpReceiver, free_port
from output_reference import ATOL_M, ATOL_R, example_frames, tracker_messages, unity_pose_of, vmc_world
from scipy.spatial.transform import Rotation
from websockets.sync.client import connect

import kinematics as kin
from llt_jax.outputs import (
    SCHEMA,
    OutputSettings,
    OutputUrl,
    Protocol,
    UdpSender,
    open_outputs,
    parse_output_url,
    protocols,
    register,
    stream_help,
    unregister,
    url_forms,
)


@pytest.fixture(scope="module")
def skeleton():
    return kin.template_skeleton()


@pytest.fixture(scope="module")
def frames(skeleton):
    """Synthetic frames with known poses (`output_reference.example_frames`)."""
    return example_frames(skeleton)


class LineOutput:
    """This test's own protocol, `line://HOST[:PORT]` (default port 47011): per frame one UDP datagram, the
    text line `PREFIX FRAME TIME X Y Z` with the hip tracker's position in Unity's axes (`frame.pose`)."""

    needs_pose = True

    def __init__(self, url: OutputUrl, settings: OutputSettings):
        self.url = url.text
        self.prefix = url.options.get("prefix", "frame")
        self.sender = UdpSender(url, settings.argument)
        self.sent = 0
        self.refused = 0
        self.closed = False

    def send(self, frame) -> None:
        x, y, z = frame.pose.tracker_positions[0].tolist()
        line = f"{self.prefix} {frame.index} {float(frame.out.time)!r} {x!r} {y!r} {z!r}\n"
        if self.sender.send(line.encode()):
            self.sent += 1
        else:
            self.refused += 1

    def describe(self) -> str:
        return f"sent {self.sent} lines to {self.url}"

    def close(self) -> None:
        self.sender.close()
        self.closed = True


LINE = Protocol(
    scheme="line",
    default_port=47011,
    help="a text line per frame (a test's protocol)",
    open=LineOutput,
    options={"prefix": "WORD: the first word of every line (default frame)"},
)


@pytest.fixture
def line_protocol():
    """`LINE` registered for one test: declared in this file, touching no module of the package."""
    register(LINE)
    yield LINE
    unregister("line")


def test_a_protocol_registered_here_is_parsed_listed_opened_and_sent_to(
    line_protocol, skeleton, frames, capsys
):
    # its URL parses with its default port and its options; its form and help are listed with the others
    assert parse_output_url("line://127.0.0.1")[:4] == ("line", "127.0.0.1", 47011, {})
    assert parse_output_url("LINE://localhost:9?prefix=x")[:4] == ("line", "localhost", 9, {"prefix": "x"})
    with pytest.raises(ValueError, match="unknown option 'prefx'; line:// takes prefix$"):
        parse_output_url("line://127.0.0.1?prefx=a")
    with pytest.raises(
        ValueError, match=r"\(unknown scheme 'lines'; registered: vmc, vrchat, vmt, udp, ws, line\)$"
    ):
        parse_output_url("lines://127.0.0.1")
    assert url_forms().startswith("vmc://HOST[:PORT] (default port 39539), ")
    assert "ws://HOST:PORT or line://HOST[:PORT] (default 47011), PORT in 1-65535" in url_forms()
    help_line = (
        "line://HOST[:PORT] (default port 47011): a text line per frame (a test's protocol); "
        "?prefix=WORD: the first word of every line (default frame)."
    )
    assert stream_help().endswith(" " + help_line)
    # and in the commands' --help (argparse wraps it: compare the words)
    from training.app.cli import main

    for command in ("track", "live"):
        with pytest.raises(SystemExit) as exit_:
            main([command, "--help"])
        assert exit_.value.code == 0
        assert help_line in " ".join(capsys.readouterr().out.split()), command
    # opened beside a built-in output, sent every frame, closed with the others
    rx, udp = UdpReceiver(), UdpReceiver()
    urls = [f"line://127.0.0.1:{rx.port}?prefix=step", f"udp://127.0.0.1:{udp.port}"]
    try:
        with open_outputs(urls, skeleton) as outputs:
            line_output = outputs.outputs[0]
            assert isinstance(line_output, LineOutput) and outputs.chain is not None  # it needs the pose
            for i, out in enumerate(frames):
                outputs.send(i, out)
            rx.wait(len(frames)), udp.wait(len(frames))
    finally:
        rx.close(), udp.close()
    assert line_output.closed
    assert [tuple(c) for c in outputs.counts()] == [(urls[0], 3, 0), (urls[1], 3, 0)]
    assert outputs.summary()[0] == f"sent 3 lines to {urls[0]}"
    assert len(rx.data) == len(udp.data) == len(frames)
    for i, (data, out) in enumerate(zip(rx.data, frames, strict=True)):
        prefix, index, t, *position = data.decode().split()
        assert (prefix, int(index), float(t)) == ("step", i, float(out.time))
        np.testing.assert_allclose(
            [float(v) for v in position], unity_pose_of(out.T_world_waist)[0], atol=1e-6
        )
        assert json.loads(udp.data[i])["frame"] == i


def test_the_registry_refuses_bad_declarations_and_a_scheme_twice(line_protocol):
    with pytest.raises(ValueError, match="register: line:// is already registered"):
        register(line_protocol)
    with pytest.raises(ValueError, match="register: expected a Protocol"):
        register("line")
    for fields, message in (
        (dict(scheme="Line"), "Protocol.scheme must be a lower-case URL scheme, got 'Line'"),
        (dict(scheme="li ne"), "Protocol.scheme must be a lower-case URL scheme, got 'li ne'"),
        (dict(default_port=0), "Protocol x: default_port must be 1-65535 or None, got 0"),
        (dict(default_port=True), "Protocol x: default_port must be 1-65535 or None, got True"),
        (dict(help="two\nlines"), "Protocol x: help must be one line of text"),
        (dict(help=" "), "Protocol x: help must be one line of text"),
        (dict(open=None), "Protocol x: open must be callable, got None"),
        (dict(options={"a": 1}), r"Protocol x: options must map names to help text, got \['a'\]"),
    ):
        declared = dict(scheme="x", default_port=1, help="h", open=LineOutput) | fields
        with pytest.raises(ValueError, match=message):
            Protocol(**declared)
    with pytest.raises(TypeError):
        line_protocol.options["prefix"] = "changed"  # declarations are frozen, their options too
    # unregistered, it is gone from every list and refused like any unknown scheme
    assert unregister("line") is line_protocol
    try:
        assert "line" not in [p.scheme for p in protocols()] and "line://" not in stream_help() + url_forms()
        with pytest.raises(
            ValueError, match=r"\(unknown scheme 'line'; registered: vmc, vrchat, vmt, udp, ws\)$"
        ):
            parse_output_url("line://127.0.0.1")
        with pytest.raises(ValueError, match="unregister: 'line' is not registered; registered: vmc, "):
            unregister("line")
    finally:
        register(line_protocol)  # for the fixture to unregister


def test_the_outputs_load_when_used_and_import_no_training():
    code = (
        "import sys, llt_jax; assert 'llt_jax.outputs' not in sys.modules; "
        "import llt_jax.outputs; loaded = [m for m in sys.modules if m.split('.')[0] == 'training']; "
        "assert not loaded, loaded; assert llt_jax.outputs.open_outputs is llt_jax.outputs._outputs.open_outputs"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_udp_and_websocket_json_lines(skeleton, frames):
    rx = UdpReceiver()
    port = free_port()
    received: list[str] = []
    try:
        outputs = open_outputs([f"udp://127.0.0.1:{rx.port}", f"ws://127.0.0.1:{port}"], skeleton)
        ws = outputs.outputs[1]
        client_ready = threading.Event()

        def client():
            with connect(f"ws://127.0.0.1:{port}/") as connection:
                client_ready.set()
                for message in connection:
                    received.append(message)

        thread = threading.Thread(target=client, daemon=True)
        thread.start()
        assert client_ready.wait(10)
        deadline = time.monotonic() + 10
        while ws.clients < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        for i, out in enumerate(frames):
            outputs.send(i, out)
        rx.wait(len(frames))
        outputs.close()  # the server sends what it holds, then closes: the client's loop ends
        thread.join(10)
    finally:
        rx.close()
    assert [c[1:] for c in outputs.counts()] == [(3, 0), (3, 0)]
    lines = [d.decode() for d in rx.data]
    assert received == lines and len(lines) == 3 and all(line.endswith("\n") for line in lines)
    messages = [json.loads(line) for line in lines]
    assert [m["frame"] for m in messages] == [0, 1, 2] and all(m["schema"] == SCHEMA for m in messages)
    m = messages[2]
    np.testing.assert_allclose(m["trunk"]["position"], frames[2].T_world_waist[:3, 3], atol=1e-6)
    assert m["trunk"]["yaw"] == pytest.approx(np.pi / 2, abs=1e-6)
    w, x, y, z = m["feet"]["left"]["quaternion_wxyz"]
    np.testing.assert_allclose(
        Rotation.from_quat([x, y, z, w]).as_matrix(), frames[2].Ts_world_foot[0, :3, :3], atol=1e-5
    )
    assert m["feet"]["left"]["visible"] is False and messages[1]["feet"]["left"]["fit"] == 2
    assert list(m["joints"]) == list(skeleton.joint_names)
    assert "sent 3 frames to udp://" in outputs.summary()[0]
    assert "sent 3 frames to the clients of ws://" in outputs.summary()[1]


def test_llt_track_streams_a_real_run_to_several_urls(tmp_path, capsys):
    """`llt track --stream URL --stream URL ...` over a short simulated walk: every frame arrives at every
    receiver and decodes to the poses in track.npz."""
    from training.app.cli import main
    from training.data.session import load_session, save_session, session_skeleton
    from training.data.simulated import simulate_session

    path = tmp_path / "walk.npz"
    save_session(path, simulate_session(21, 0.03, imu=False))  # 54 frames at 30 fps, no IMU
    vmc, vrchat, vmt, udp = OscReceiver(), OscReceiver(), OscReceiver(), UdpReceiver()
    urls = [
        f"vmc://127.0.0.1:{vmc.port}",
        f"vrchat://127.0.0.1:{vrchat.port}",
        f"vmt://127.0.0.1:{vmt.port}",
        f"udp://127.0.0.1:{udp.port}",
    ]
    try:
        args = ["track", str(path), "--out", str(tmp_path / "out"), "--no-video"]
        assert main(args + [a for url in urls for a in ("--stream", url)]) == 0, capsys.readouterr().err
        track = np.load(tmp_path / "out" / "track.npz")
        n = len(track["time"])
        vmc.wait(n), vrchat.wait(8 * n), vmt.wait(3 * n + 3), udp.wait(n)
    finally:
        for rx in (vmc, vrchat, vmt, udp):
            rx.close()
    printed = capsys.readouterr().out
    for url in urls:
        assert f"sent {n} frames to {url}" in printed
    assert n == 54 and len(vmc.datagrams) == n and len(vrchat.datagrams) == 8 * n
    assert len(vmt.datagrams) == 3 * n + 3 and len(udp.data) == n
    skeleton = session_skeleton(load_session(path))
    fk = np.asarray(kin.forward_kinematics(skeleton, track["q"]), np.float64)
    for i in range(n):
        world = vmc_world(vmc.datagrams[i][1])
        p, R = unity_pose_of(track["T_world_waist"][i])
        np.testing.assert_allclose(world["Hips"][0], p, atol=ATOL_M)
        np.testing.assert_allclose(world["Hips"][1], R, atol=ATOL_R)
        ms = [m for _, one in vrchat.datagrams[8 * i : 8 * (i + 1)] for m in one]
        vmt_ms = [m for _, one in vmt.datagrams[3 * i : 3 * (i + 1)] for m in one]
        for f, side in enumerate(("Left", "Right")):
            p, R = unity_pose_of(track["Ts_world_foot"][i, f])
            np.testing.assert_allclose(world[f"{side}Foot"][0], p, atol=ATOL_M)
            np.testing.assert_allclose(world[f"{side}Foot"][1], R, atol=ATOL_R)
            knee = (
                track["T_world_waist"][i].astype(np.float64)
                @ fk[i, skeleton.link_index(f"{side.lower()}_shank")]
            )
            np.testing.assert_allclose(world[f"{side}LowerLeg"][0], unity_pose_of(knee)[0], atol=ATOL_M)
            p_vrc, R_vrc = tracker_messages(ms, f"/tracking/trackers/{2 + f}")
            np.testing.assert_allclose(p_vrc, p, atol=ATOL_M)
            np.testing.assert_allclose(R_vrc, R, atol=ATOL_R)
            args_vmt = vmt_ms[1 + f][2]
            np.testing.assert_allclose(args_vmt[3:6], p, atol=ATOL_M)
            np.testing.assert_allclose(Rotation.from_quat(args_vmt[6:10]).as_matrix(), R, atol=ATOL_R)
        assert abs(vmc.datagrams[i][1][-1][2][0] - track["time"][i]) < 1e-6
        line = json.loads(udp.data[i])
        assert line["frame"] == i
        np.testing.assert_allclose(line["joints"][skeleton.joint_names[3]], track["q"][i, 3], atol=1e-6)


def test_bad_urls_are_named(skeleton, tmp_path, capsys):
    forms = (
        r"--stream: expected vmc://HOST\[:PORT\] \(default port 39539\), "
        r"vrchat://HOST\[:PORT\] \(default 9000\)"
    )
    for url in (
        "udp://host:notaport",
        "tcp://x:1",
        "vmc://",
        "vmc://:39539",
        "vrchat://host name:9000",
        "vmc://host:70000",
        "vmt://host:0",
        "udp://127.0.0.1",
        "ws://127.0.0.1",
        "vmc://127.0.0.1:39539/path",
        "vmc://user@127.0.0.1",
        "127.0.0.1:39539",
    ):
        with pytest.raises(ValueError, match=forms) as err:
            parse_output_url(url)
        assert repr(url) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ValueError, match=r"got 'udp://127.0.0.1' \(udp:// needs a port\)$"):
        parse_output_url("udp://127.0.0.1")
    with pytest.raises(ValueError, match=r"\(a URL here has no path\)$"):
        parse_output_url("vmc://127.0.0.1:39539/path")
    assert parse_output_url("vmc://127.0.0.1")[1:3] == ("127.0.0.1", 39539)
    assert parse_output_url("vrchat://[::1]")[1:3] == ("::1", 9000)
    assert parse_output_url("VMT://LocalHost")[:3] == ("vmt", "localhost", 39570)
    for url, message in (
        ("vrchat://127.0.0.1?kneez=1", "unknown option 'kneez'; vrchat:// takes head, head_offset, knees"),
        ("vmc://127.0.0.1?knees=1", "unknown option 'knees'; vmc:// takes no options"),
        ("vrchat://127.0.0.1?knees=2", "option knees must be 0 or 1, got '2'"),
        ("vrchat://127.0.0.1?head_offset=1,2", "option head_offset must be X,Y,Z in metres"),
        ("vrchat://127.0.0.1?head_offset=nan,0,0", "option head_offset must be X,Y,Z in metres"),
        ("vmt://127.0.0.1?index=56", "option index must be 0 to 55, got '56'"),
        ("vmt://127.0.0.1?mode=2", "option mode must be 1 or 7, got '2'"),
        ("vmt://127.0.0.1?index=1&index=2", "option 'index' given twice"),
    ):
        with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")) as err:
            open_outputs([url], skeleton)
        assert err.value.args[0].startswith(f"--stream {url!r}: ")
    with pytest.raises(ValueError, match="--live: expected vmc://"):
        open_outputs(["vmc://:1"], skeleton, argument="--live")
    # a WebSocket port in use; and the outputs opened before a bad one are closed again
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        url = f"ws://127.0.0.1:{busy.getsockname()[1]}"
        with pytest.raises(ValueError, match=f"--stream '{url}': cannot listen on 127.0.0.1:"):
            open_outputs(["vmc://127.0.0.1", url], skeleton)
    # on the command line: one line, exit status 2, before the input is even read
    from training.app.cli import main

    (tmp_path / "walk.npz").write_bytes(b"")  # never read: the URL is refused first
    assert (
        main(["track", str(tmp_path / "walk.npz"), "--out", str(tmp_path / "o"), "--stream", "vmc://:1"]) == 2
    )
    err = capsys.readouterr().err.strip()
    assert err.startswith("llt: error: --stream: expected vmc://HOST[:PORT]") and "\n" not in err


def test_nobody_listening_is_counted_not_raised(skeleton, frames):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nobody listens there
    urls = [f"{scheme}://127.0.0.1:{port}" for scheme in ("vmc", "vrchat", "vmt", "udp")]
    with open_outputs(urls, skeleton) as outputs:
        for i in range(6):
            outputs.send(i, frames[i % 3])
            time.sleep(0.01)  # the ICMP "port unreachable" of one frame refuses the next
    for url, sent, refused in outputs.counts():
        assert sent + refused == 6 and refused >= 2, (url, sent, refused)
    assert all("refused by the network" in line for line in outputs.summary())


def test_a_slow_websocket_client_misses_frames_and_stalls_nothing(skeleton, frames):
    port = free_port()
    outputs = open_outputs([f"ws://127.0.0.1:{port}"], skeleton)
    ws = outputs.outputs[0]
    ws.max_buffer = 1 << 14  # a small limit, so that a few hundred frames overflow it
    slow = socket.socket()  # a WebSocket client that never reads, on a slow link (small buffers)
    slow.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    slow.connect(("127.0.0.1", port))
    slow.sendall(
        b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    fast: list[str] = []
    try:
        with connect(f"ws://127.0.0.1:{port}/") as reader:
            deadline = time.monotonic() + 10
            while ws.clients < 2 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert ws.clients == 2
            for connection in ws._server.connections:  # the server's end of the slow link
                if connection.remote_address[1] == slow.getsockname()[1]:
                    connection.transport.get_extra_info("socket").setsockopt(
                        socket.SOL_SOCKET, socket.SO_SNDBUF, 4096
                    )
            longest = 0.0
            for i in range(3000):
                t0 = time.perf_counter()
                outputs.send(i, frames[i % 3])
                longest = max(longest, time.perf_counter() - t0)
                if i % 50 == 0:
                    while True:  # the reading client keeps up
                        try:
                            fast.append(reader.recv(timeout=0))
                        except TimeoutError:
                            break
            time.sleep(0.2)
            while True:
                try:
                    fast.append(reader.recv(timeout=0.2))
                except TimeoutError:
                    break
    finally:
        slow.close()
        outputs.close()
    assert ws.refused > 100  # the slow client missed frames
    assert len(fast) == 3000  # the reading one got every frame
    assert ws.sent == 3000 + (3000 - ws.refused)
    assert longest < 0.25  # no send waited for a client (a blocked one would wait for ever)
