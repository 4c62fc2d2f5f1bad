"""The wire format of the zenoh transport (CDR payloads, keys, attachments, options) and the
agent's network imperfections (loss at the sender, delays), without processes."""

from __future__ import annotations

import re
import struct

import numpy as np
import pytest

from ltv_mpc.errors import ConfigError
from sim.channel import Message, NetworkConfig
from sim.scenario import load_scenario
from sim.transport.agent_process import AgentProcess
from sim.transport.codec import (
    Keys,
    decode_attachment,
    decode_point,
    decode_vector,
    encode_attachment,
    encode_point,
    encode_vector,
    name_in,
)
from sim.transport.launcher import Kill, check_scenario
from sim.transport.session import FlyConfig


def test_point_is_cdr_le_geometry_msgs_point() -> None:
    payload = encode_point((1.5, -2.25, 0.0))
    assert payload[:4] == bytes([0x00, 0x01, 0x00, 0x00])
    assert len(payload) == 28
    assert payload[4:] == struct.pack("<ddd", 1.5, -2.25, 0.0)
    assert decode_point(payload) == (1.5, -2.25, 0.0)


def test_vector_is_float64_multiarray_with_empty_layout() -> None:
    x = np.array([4.0, 2.0, 5.0, 0.1, -0.2, 0.3])
    payload = encode_vector(x)
    # header, dim length 0, data_offset 0, data length, padding to 8, data
    assert payload[:20] == bytes([0, 1, 0, 0]) + struct.pack("<III", 0, 0, 6) + bytes(4)
    assert len(payload) == 20 + 8 * 6
    np.testing.assert_array_equal(decode_vector(payload), x)


@pytest.mark.parametrize("payload", [b"", b"\x00\x01\x00\x00" + bytes(16),
                                     b"\x01\x00\x00\x00" + bytes(24)])
def test_bad_point_payload_is_rejected(payload: bytes) -> None:
    with pytest.raises(ValueError, match="theta payload"):
        decode_point(payload)


def test_keys_and_names() -> None:
    k = Keys("wind-abc123")
    assert k.state(0) == "ltv/wind-abc123/agent0/state"
    assert k.input(1) == "ltv/wind-abc123/agent1/input"
    assert k.theta() == "ltv/wind-abc123/group0/theta"
    assert k.alive("plant") == "ltv/wind-abc123/plant/alive"
    assert name_in(k.alive("agent1")) == "agent1"
    with pytest.raises(ConfigError, match="run"):
        Keys("a/b")
    with pytest.raises(ConfigError, match="run"):
        Keys("*")


def test_attachment_round_trip() -> None:
    fields = {"sender": 1, "seq": 7, "step": 12, "stamp": 1.25}
    assert decode_attachment(encode_attachment(fields)) == fields
    assert decode_attachment(None) == {}


def test_kill_option() -> None:
    assert Kill.parse("agent1@2.5") == Kill(agent=1, t=2.5)
    assert Kill.parse("0@0") == Kill(agent=0, t=0.0)
    for bad in ("1", "x@2", "1@-1", "-1@2"):
        with pytest.raises(ConfigError, match="--kill"):
            Kill.parse(bad)


def test_unsupported_network_features_are_one_line_errors() -> None:
    s = load_scenario("nominal")
    with pytest.raises(ConfigError, match=r"network\.resend"):
        check_scenario(s.replace(network=NetworkConfig(resend="ack")), [])
    with pytest.raises(ConfigError, match=r"network\.duplicate"):
        check_scenario(s.replace(network=NetworkConfig(duplicate=0.1)), [])
    with pytest.raises(ConfigError, match="--kill"):
        check_scenario(s, [Kill(agent=2, t=1.0)])


@pytest.mark.parametrize(("name", "key"), [("fleet", "agent"), ("pairs", "agent"),
                                           ("solo", "agent"), ("wind-boat", "landing.mode")])
def test_what_fly_does_not_run_is_refused_in_one_line(name: str, key: str) -> None:
    with pytest.raises(ConfigError, match=rf"^{re.escape(key)}: got ") as info:
        check_scenario(load_scenario(name), [])
    assert "\n" not in str(info.value) and "ltv-mpc simulate" in str(info.value)


class _Recorder:
    """Stands in for a zenoh publisher."""

    def __init__(self) -> None:
        self.puts: list[tuple[bytes, bytes]] = []

    def put(self, payload: bytes, *, attachment: bytes) -> None:
        self.puts.append((payload, attachment))


def _agent_node(network: NetworkConfig, index: int = 0) -> AgentProcess:
    s = load_scenario("wind").replace(network=network)
    cfg = FlyConfig(run="test-000000", scenario_file="unused.toml", out_dir="unused",
                    realtime=False, listen=(), connect=())
    return AgentProcess(cfg, s, index)


def _messages(n: int) -> list[Message]:
    return [Message(sender=0, t_sent=0.1 * k, step=k, theta=(float(k), 0.0, 0.0))
            for k in range(n)]


def test_loss_is_drawn_at_the_sender_seeded_and_keeps_sequence_numbers() -> None:
    runs = []
    for _ in range(2):
        node, pub = _agent_node(NetworkConfig(loss=0.3, seed=4)), _Recorder()
        sent = [node._put_theta(pub, m) for m in _messages(400)]
        runs.append(sent)
        assert [m["seq"] for m in sent] == list(range(400))
        lost = sum(m["lost"] for m in sent)
        assert node.lost == lost and len(pub.puts) == node.put_count == 400 - lost
        assert 0.2 < lost / 400 < 0.4  # a Bernoulli(0.3) count, binomial sd 0.023
        seqs = [decode_attachment(a)["seq"] for _, a in pub.puts]
        assert seqs == [m["seq"] for m in sent if not m["lost"]]
        assert [decode_point(p)[0] for p, _ in pub.puts] == [
            float(m["step"]) for m in sent if not m["lost"]]
    assert runs[0] == runs[1]  # seeded
    other = _agent_node(NetworkConfig(loss=0.3, seed=4), index=1)
    assert [other._put_theta(_Recorder(), m)["lost"] for m in _messages(400)] != [
        m["lost"] for m in runs[0]]  # each sender has its own stream


@pytest.mark.parametrize(("mode", "delay", "first_due"), [("sequential", 0, 5),
                                                         ("sequential", 2, 7),
                                                         ("parallel", 0, 6),
                                                         ("parallel", 2, 8)])
def test_received_messages_are_due_after_min_delay_and_delay_steps(
        mode: str, delay: int, first_due: int) -> None:
    node = _agent_node(NetworkConfig(delay_steps=delay), index=1)
    node.s = node.s.replace(mode=mode)
    node.min_delay = 0 if mode == "sequential" else 1
    node.inbox.theta = [Message(sender=0, t_sent=0.5, step=5, theta=(1.0, 2.0, 0.0))]
    assert node._due(first_due - 1) == []
    assert [m.step for m in node._due(first_due)] == [5]
    assert node.inbox.theta == []


def test_fly_refuses_a_connect_endpoint_before_writing_anything(tmp_path) -> None:
    from sim.transport.launcher import fly

    out = tmp_path / "run"
    with pytest.raises(ConfigError, match=r"^connect: got 'tcp/foo' \(no <host>:<port> "
                                          r"address\), expected an endpoint ") as info:
        fly(load_scenario("nominal"), out_dir=out, connect=["tcp/127.0.0.1:7447", "tcp/foo"])
    assert "\n" not in str(info.value)
    assert not out.exists()
