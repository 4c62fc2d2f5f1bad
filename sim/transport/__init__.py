"""Agents as separate OS processes over zenoh (``ltv-mpc fly``).

:mod:`sim.transport.codec`
    Key expressions and payloads: CDR (ROS 2-compatible) encodings of theta, states and
    inputs, and the JSON attachments that carry sender, sequence number and send stamp.
:mod:`sim.transport.session`
    The zenoh configuration (peer mode, multicast scouting off, explicit endpoints on
    127.0.0.1) and what every process shares: liveliness, the ready handshake, logging.
:mod:`sim.transport.agent_process`, :mod:`sim.transport.plant_process`
    The two kinds of process: one per agent (its MPC, trigger and copy of theta, i.e. a
    :class:`sim.agent.Agent`), and one plant that integrates every vehicle.
:mod:`sim.transport.launcher`
    Starts them, runs the handshake and the clock, stops them, writes the summary.

The wire format is documented in ``docs/transport.md``.
"""
