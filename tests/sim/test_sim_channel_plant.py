"""Channel delivery and counters; plant integration and disturbances."""

import numpy as np
import pytest

from ltv_mpc import Boat, ConfigError, Quadcopter
from sim.channel import Channel, Message, NetworkConfig
from sim.disturbances import AgentDisturbance, Gust, Wind
from sim.plant import plant_step


def _msg(sender, step):
    return Message(sender=sender, t_sent=0.1 * step, step=step, theta=(0.0, float(step), 0.0))


def test_perfect_channel_delivers_to_others_and_counts():
    ch = Channel(3)
    ch.send(_msg(0, 4))
    assert ch.deliver(0, 4) == ()
    assert [m.sender for m in ch.deliver(1, 4)] == [0]
    assert ch.deliver(1, 4) == ()
    assert len(ch.deliver(2, 5)) == 1
    assert ch.counters.sent == 1 and ch.counters.delivered == 2


def test_min_delay_and_network_delay():
    ch = Channel(2, NetworkConfig(delay_steps=2))
    ch.send(_msg(0, 1), min_delay=1)
    assert ch.deliver(1, 3) == ()
    assert len(ch.deliver(1, 4)) == 1


def test_seeded_loss_is_reproducible():
    def lost(seed):
        ch = Channel(2, NetworkConfig(loss=0.5, seed=seed))
        for k in range(50):
            ch.send(_msg(0, k))
        return ch.counters.lost

    assert lost(3) == lost(3)
    assert 0 < lost(3) < 50


def test_network_config_validation():
    with pytest.raises(ConfigError, match=r"network\.loss"):
        NetworkConfig(loss=1.5)


def test_wind_window_acts_on_velocity_states():
    d = AgentDisturbance((3, 4, 5), 9, (Wind(start=0.5, stop=2.0, acceleration=(0, 8, 0)),))
    w = d([0.4, 0.5, 1.99, 2.0])
    np.testing.assert_array_equal(w[:, 4], [0, 8, 8, 0])
    assert np.count_nonzero(w) == 2


def test_gust_is_seeded():
    g1 = Gust(start=0.0, stop=1.0, std=(1.0, 1.0, 0.0), seed=7)
    g2 = Gust(start=0.0, stop=1.0, std=(1.0, 1.0, 0.0), seed=7)
    t = np.linspace(0, 0.99, 30)
    np.testing.assert_array_equal(g1(t), g2(t))
    assert np.all(g1(t)[:, 2] == 0.0)


@pytest.mark.parametrize("model", [Quadcopter(), Boat()])
def test_rk4_plant_matches_solve_ivp(model):
    rng = np.random.default_rng(0)
    x = 0.1 * rng.standard_normal(model.nx)
    u = 0.5 * model.u_upper * rng.uniform(-1, 1, model.nu)
    wind = AgentDisturbance(model.disturbance_channels, model.nx,
                            (Wind(start=0.0, stop=1.0, acceleration=(1.0, -2.0, 0.0)),))
    a = plant_step(model, x, u, 0.0, 0.1, wind, substeps=10)
    b = plant_step(model, x, u, 0.0, 0.1, wind, integrator="solve_ivp")
    np.testing.assert_allclose(a, b, atol=1e-8)


def test_wind_changes_the_velocity_by_its_integral():
    q = Quadcopter()
    x0 = np.zeros(9)
    u = np.zeros(4)
    calm = plant_step(q, x0, u, 0.0, 0.1)
    windy = plant_step(q, x0, u, 0.0, 0.1, AgentDisturbance(
        q.disturbance_channels, 9, (Wind(start=0.0, stop=1.0, acceleration=(0, 8, 0)),)))
    # hover with linear drag 0.1 1/s: dv = 8 (1 - e^{-0.01}) / 0.1
    assert windy[4] - calm[4] == pytest.approx(80 * (1 - np.exp(-0.01)), rel=1e-9)
