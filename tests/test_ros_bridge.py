"""``vdamp ros-bridge`` against peers that follow rmw_zenoh's documented formats exactly (keys,
liveliness tokens, attachments; CDR bytes from rosbags' serializer), through a real Zenoh router
on loopback (a Python session in router mode on a free port)."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

pytest.importorskip("rosbags")

import zenoh  # noqa: E402

from tests.ros_bags import JS, Msg, serialize, typestore  # noqa: E402
from vdamp_dash import wire  # noqa: E402
from vdamp_dash.estimator_service import EstimatorService  # noqa: E402
from vdamp_dash.ros import rmw_zenoh as rz  # noqa: E402
from vdamp_dash.ros.bridge import RosBridge  # noqa: E402
from vdamp_dash.zenoh_conf import free_tcp_endpoint, test_config  # noqa: E402

TS = typestore()
DAMPING = 2.5


@pytest.fixture
def router() -> Iterator[str]:
    ep = free_tcp_endpoint()
    with zenoh.open(test_config(listen=ep, mode="router")):
        yield ep


def _wait(cond, timeout: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


class Robot:
    """A ROS 2 node on rmw_zenoh as the documents describe it: a JointState publisher."""

    def __init__(self, session: zenoh.Session, distro: str, keyed: bool = False) -> None:
        self.session = session
        h = rz.type_hash(JS, distro)
        node = rz.Node(0, str(session.info.zid()), 0, "joint_state_broadcaster")
        self.token_text = node.topic_token("MP", 1, "/joint_states", JS, h, rz.qos_chunk())
        self.token = session.liveliness().declare_token(self.token_text)
        self.gid = rz.gid_of(self.token_text)
        # BLOCK: the tests count every message the bridge gets; a loaded machine's transport
        # may drop samples sent with the default (DROP), and then the counts are not exact
        self.pub = session.declare_publisher(
            rz.data_key(0, "/joint_states", JS, h), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.keyed = keyed
        self.seq = 0

    def send(self, data: bytes) -> None:
        self.seq += 1
        enc = rz.encode_keyed_attachment if self.keyed else rz.encode_attachment
        self.pub.put(data, attachment=enc(self.seq, time.time_ns(), self.gid))

    def motion(self, n: int, names=("a", "b")) -> list[Msg]:
        t = np.arange(n) / 500.0
        out = []
        for k in range(n):
            v = [2.0 * np.sin(2 * np.pi * 1.3 * t[k]), 1.5 * np.cos(2 * np.pi * 0.9 * t[k])]
            order = list(names) if k % 2 else list(names)[::-1]  # the order changes
            vel = [v[names.index(j)] for j in order]
            out.append(
                Msg(
                    1_700_000_000_000_000_000 + k * 2_000_000,
                    order,
                    [0.1 * x for x in vel],
                    vel,
                    [DAMPING * x for x in vel],
                )
            )
        return out

    def close(self) -> None:
        self.token.undeclare()
        self.pub.undeclare()


class RosCli:
    """What ``ros2 topic list/echo`` on rmw_zenoh does: read the graph's liveliness tokens,
    subscribe to a topic's exact data key (type hash included)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.got: list[tuple[bytes, bytes | None]] = []

    def tokens(self) -> list[rz.Token]:
        replies = self.session.liveliness().get("@ros2_lv/0/**", timeout=5.0)
        out = [rz.parse_token(str(r.ok.key_expr)) for r in replies if r.ok is not None]
        return [t for t in out if t is not None]

    def echo(self, key: str):
        def on(s: zenoh.Sample) -> None:
            att = s.attachment
            self.got.append((s.payload.to_bytes(), None if att is None else att.to_bytes()))

        return self.session.declare_subscriber(key, on)


@pytest.mark.parametrize("distro,keyed", [("jazzy", False), ("humble", True)])
def test_bridge_forwards_joint_states_and_publishes_the_damping_to_ros(router, distro, keyed):
    # (peers listen, as rmw_zenoh's do: peers that do not are not routed to each other)
    conf = lambda: test_config(connect=router, listen=free_tcp_endpoint())  # noqa: E731
    samples: list[wire.SampleFields] = []
    with (
        zenoh.open(conf()) as robot_s,
        zenoh.open(conf()) as vdamp_s,
        zenoh.open(conf()) as cli_s,
    ):
        robot = Robot(robot_s, distro, keyed)
        ros = RosCli(cli_s)
        sub = vdamp_s.declare_subscriber(
            wire.sample_key("arm"), lambda s: samples.append(wire.read_sample(s.payload.to_bytes()))
        )
        with (
            EstimatorService(vdamp_s, device="arm"),
            RosBridge(vdamp_s, "arm", joints=["b", "a"], node_name="vdamp_bridge") as bridge,
        ):
            assert _wait(lambda: robot.pub.matching_status.matching)
            msgs = robot.motion(1200)
            robot.send(serialize(TS, msgs[0]))
            assert _wait(lambda: bridge._ros_pub is not None)  # the hash is known: MP declared
            damping_key = rz.data_key(0, "/vdamp/damping", JS, rz.type_hash(JS, distro))
            assert bridge.damping_key() == damping_key
            echo = ros.echo(damping_key)
            assert _wait(lambda: bridge._ros_pub.matching_status.matching)
            for m in msgs[1:]:
                robot.send(serialize(TS, m))
                time.sleep(0.0005)
            robot.send(b"\x00\x01\x00\x00\x02")  # truncated: ignored, counted
            robot.pub.put(serialize(TS, msgs[-1]), attachment=b"\x07junk")  # decoded anyway
            assert _wait(lambda: len(samples) >= len(msgs) - 50)
            assert _wait(lambda: len(ros.got) >= len(msgs) - 100)
            # (the graph as a late-joining ros2 CLI queries it: until the three have answered)
            tokens: list[rz.Token] = []

            def three_tokens() -> bool:
                # (one query's answer is kept: the next may come back before every token does)
                tokens[:] = ros.tokens()
                return len([t for t in tokens if t.node == "vdamp_bridge"]) == 3

            assert _wait(three_tokens)
            assert _wait(lambda: bridge.core.ignored)
            assert _wait(lambda: bridge.core.attachments["unreadable"] == 1)  # the last one
            core = bridge.core
        sub.undeclare()
        echo.undeclare()
        robot.close()
    # the samples: joints by name, in the order asked for, whatever the order in the message
    by_stamp = {m.stamp_ns: m for m in msgs}
    for s in samples:
        m = by_stamp[s.stamp_ns]
        want = [m.velocity[list(m.name).index(j)] for j in ("b", "a")]
        assert list(s.velocity) == want
        assert list(s.torque) == [DAMPING * x for x in want]
    assert core.distro == distro
    assert core.attachments["keyed" if keyed else "compact"] == core.counts["joint_states"] - 1
    assert core.attachments["unreadable"] == 1
    assert any(r.startswith("malformed CDR: truncated") for r in core.ignored)
    # the graph: node, subscription and publisher tokens that parse as rmw_zenoh parses them
    mine = [t for t in tokens if t.node == "vdamp_bridge"]
    assert sorted(t.kind for t in mine) == ["MP", "MS", "NN"]
    mp = next(t for t in mine if t.kind == "MP")
    ms = next(t for t in mine if t.kind == "MS")
    assert (mp.topic, mp.type_name, mp.type_hash) == (
        "/vdamp/damping",
        "sensor_msgs::msg::dds_::JointState_",
        rz.type_hash(JS, distro),
    )
    assert (ms.topic, ms.type_hash) == ("/joint_states", rz.type_hash(JS, distro))
    assert mp.qos.split(":")[:3] == ["1", "2", "1,10"]
    # the damping as ROS 2 sees it: rosbags deserializes it, the attachment is rmw_zenoh's
    first_seq = None
    mp_text = next(
        k for k in bridge.tokens() if "/MP/" in k
    )  # (the bridge's token text, as in the graph)
    for k, (payload, att) in enumerate(ros.got):
        msg = TS.deserialize_cdr(payload, JS)
        assert list(msg.name) == ["b", "a"] and len(msg.effort) == 2
        assert len(att) == 33 and att[16] == 0x10
        a = rz.decode_attachment(att)
        first_seq = a.sequence_number if first_seq is None else first_seq
        assert a.sequence_number == first_seq + k and a.gid == rz.gid_of(mp_text)
    assert first_seq - 1 == core._seq - len(ros.got)  # numbered from 1 (any missed: the first)
    last = TS.deserialize_cdr(ros.got[-1][0], JS)
    assert np.allclose(last.effort, DAMPING, rtol=0.05)  # the estimated damping of b and a
    assert last.header.stamp.sec * 10**9 + last.header.stamp.nanosec in by_stamp


def test_float64_multi_array_and_the_command_from_a_fresh_process(router, tmp_path):
    """``vdamp ros-bridge`` as a process (``--connect`` to the router, multicast off), its
    estimator inside, publishing Float64MultiArray."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "vdamp_dash.cli", "ros-bridge", "--device", "arm2",
         "--msg-type", "float64_multi_array", "--ros-distro", "jazzy",
         "--connect", router, "--no-multicast", "--listen", free_tcp_endpoint()],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()
    try:
        with (
            zenoh.open(test_config(connect=router, listen=free_tcp_endpoint())) as robot_s,
            zenoh.open(test_config(connect=router, listen=free_tcp_endpoint())) as cli_s,
        ):
            ros = RosCli(cli_s)
            key = rz.data_key(
                0,
                "/vdamp/damping",
                "std_msgs/msg/Float64MultiArray",
                rz.TYPE_HASHES["std_msgs/msg/Float64MultiArray"],
            )
            echo = ros.echo(key)
            robot = Robot(robot_s, "jazzy")
            assert _wait(lambda: robot.pub.matching_status.matching, 60), "".join(lines)
            assert _wait(
                lambda: any(t.node == "vdamp_bridge" and t.kind == "MP" for t in ros.tokens()), 30
            )
            deadline = time.monotonic() + 60
            for m in robot.motion(4000):
                robot.send(serialize(TS, m))
                time.sleep(0.0005)
                if len(ros.got) > 600 or time.monotonic() > deadline:
                    break
            assert _wait(lambda: len(ros.got) > 200, 30), "".join(lines)
            echo.undeclare()
            robot.close()
    finally:
        proc.terminate()
        proc.wait(20)
    data = rz.decode_attachment(ros.got[-1][1])
    assert data.layout == "compact" and data.sequence_number >= len(ros.got)
    arr = TS.deserialize_cdr(ros.got[-1][0], "std_msgs/msg/Float64MultiArray")
    assert arr.layout.dim[0].label == "damping" and arr.layout.dim[0].size == 2
    assert np.allclose(arr.data, DAMPING, rtol=0.05)
    assert proc.returncode in (0, -15)


def test_the_one_command_serves_the_dashboard(router, tmp_path):
    """``vdamp ros-bridge --dash``: the bridge, the estimator and the dashboard in one process."""
    import urllib.request

    from vdamp_dash.bench.dash import start_dashboard_process, stop_process
    from vdamp_dash.live.zenoh_conf import free_tcp_port

    port = free_tcp_port()
    args = ["--device", "arm3", "--dash", "--port", str(port), "--recordings", str(tmp_path)]
    args += ["--connect", router, "--no-multicast", "--listen", free_tcp_endpoint()]
    proc, url, lines = start_dashboard_process("ros-bridge", args, 120)
    try:
        assert url == f"http://127.0.0.1:{port}"
        with urllib.request.urlopen(url, timeout=30) as r:
            assert r.status == 200 and b"<html" in r.read().lower()
        assert _wait(lambda: any("damping on /vdamp/damping" in x for x in lines), 30)
    finally:
        stop_process(proc)
