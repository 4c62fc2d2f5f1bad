"""Lossy, late and duplicated messages; the acknowledgement mechanism restores agreement."""

from types import SimpleNamespace

import numpy as np
import pytest

from ltv_mpc import ConfigError, Quadcopter
from sim.agent import Agent
from sim.campaign import SerialExecutor, loss_sweep, sweep_table
from sim.channel import Channel, Message, NetworkConfig
from sim.rendezvous import ThetaSet
from sim.scenario import builtin, dumps, loads


def _msg(sender, step, **kw):
    return Message(sender=sender, t_sent=0.1 * step, step=step, theta=(0.0, float(step), 0.0),
                   **kw)


def test_duplicate_is_delivered_again_one_step_later_and_ignored():
    ch = Channel(2, NetworkConfig(duplicate=0.999999, seed=1))
    ch.send(_msg(0, 2))
    first, second = ch.deliver(1, 2), ch.deliver(1, 3)
    assert len(first) == len(second) == 1 and ch.counters.duplicated == 1
    agent = _agent(1)
    assert agent.receive(first) == 1 and agent.receive(second) == 0


def test_loss_is_per_recipient_and_unicast_reaches_only_its_recipient():
    ch = Channel(3, NetworkConfig(loss=0.5, seed=0))
    for k in range(200):
        ch.send(_msg(0, k))
    got1 = sum(len(ch.deliver(1, k)) for k in range(200))
    got2 = len(ch.deliver(2, 200))
    assert got1 + got2 + ch.counters.lost == 400 and 150 < ch.counters.lost < 250
    uni = Channel(3)
    uni.send(_msg(0, 1, kind="ack", recipient=2, version=(0, 2)))
    assert uni.deliver(1, 1) == () and len(uni.deliver(2, 1)) == 1
    assert uni.counters.acks == 1 and uni.counters.floats_sent == 0


def test_delay_holds_messages_until_due():
    ch = Channel(2, NetworkConfig(delay_steps=3))
    ch.send(_msg(0, 5))
    assert all(ch.deliver(1, k) == () for k in range(5, 8)) and len(ch.deliver(1, 8)) == 1


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"resend": "maybe"}, "network.resend"), ({"resend_after": 0}, "network.resend_after"),
    ({"delay_steps": True}, "network.delay_steps"), ({"seed": -1}, "network.seed"),
    ({"duplicate": 1.0}, "network.duplicate")])
def test_network_config_errors(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        NetworkConfig(**kwargs)


def test_network_table_round_trips_including_the_mechanism():
    s = builtin("wind").replace(network=NetworkConfig(resend="ack", resend_after=2))
    assert loads(dumps(s)) == s


def _agent(index, resend="none"):
    stub = SimpleNamespace(model=Quadcopter(), alpha_bar=0.2, P_terminal=np.eye(9),
                           options=SimpleNamespace(max_fallbacks=5))
    return Agent(index, stub, np.zeros(3), eta=0.1, epsilon=0.1, theta_set=ThetaSet(),
                 alpha_policy="fixed", n_agents=2, resend=resend, resend_after=3)


def test_ack_protocol_resends_until_acknowledged():
    owner, peer = _agent(0, "ack"), _agent(1, "ack")
    owner.theta, owner.stamp = np.array([1.0, 0.0, 0.0]), (3, 0)
    owner._unacked, owner._last_broadcast = {1}, 3  # as after its update at step 3
    assert owner._agreement_messages(5, 0.5) == ()
    (resend,) = owner._agreement_messages(6, 0.6)
    assert resend.resend and resend.stamp == (3, 0) and resend.step == 6
    assert peer.receive([resend]) == 1 and peer.stamp == (3, 0)
    (ack,) = peer._agreement_messages(6, 0.6)
    assert ack.kind == "ack" and ack.recipient == 0 and ack.stamp == (3, 0)
    owner.receive([ack])
    assert owner._agreement_messages(20, 2.0) == ()


@pytest.mark.slow
def test_ack_mechanism_restores_agreement_under_heavy_loss():
    s = builtin("wind").replace(duration=12.0)
    rows = loss_sweep(s, [0.5], [0, 1], executor=SerialExecutor())
    by = {(r["resend"], r["seed"]): r for r in rows}
    for seed in (0, 1):
        paper, ack = by[("none", seed)], by[("ack", seed)]
        assert ack["theta_disagreement_final"] < 1e-9
        assert ack["disagreement_steps"] <= paper["disagreement_steps"]
        assert ack["messages_sent"] > paper["messages_sent"]
        assert ack["messages_acks"] > 0 and paper["messages_acks"] == 0
    table = sweep_table(rows)
    assert [(t["loss"], t["resend"], t["runs"]) for t in table] == [(0.5, "ack", 2),
                                                                     (0.5, "none", 2)]
