"""What a zenoh endpoint given to ``ltv-mpc fly --connect`` must look like (pure Python, no
imports of the library: the command line checks it before any work)."""

from __future__ import annotations

import re

#: Protocols of the zenoh links the transport's sessions open with a ``<host>:<port>`` address
#: (``unixsock-stream/<path>`` besides); zenoh builds others (serial, vsock) without unicast.
HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")

#: What an endpoint looks like, for error messages.
ENDPOINT_FORM = ("an endpoint <protocol>/<host>:<port> such as tcp/192.168.1.5:7447 (protocol "
                 f"{', '.join(HOST_PORT_PROTOCOLS)}) or unixsock-stream/<path>")

_HOST = re.compile(r"[A-Za-z0-9_.-]+|\[[0-9A-Fa-f:.]+(%[A-Za-z0-9]+)?\]")


def endpoint_problem(text: object) -> str | None:
    """``None`` for an endpoint ``<protocol>/<address>[?<metadata>][#<config>]`` that the
    transport can open, else what is wrong with it, in words.

    A ``tcp``, ``udp``, ``tls``, ``quic`` or ``ws`` address is ``<host>:<port>`` (a name, an
    IPv4 address or a bracketed IPv6 address, and a port in 1..65535); ``unixsock-stream``
    takes a path. zenoh itself accepts ``tcp/foo`` and never connects, and refuses other
    protocols only when the session opens.
    """
    if not isinstance(text, str):
        return "not a string"
    protocol, sep, rest = text.partition("/")
    address = rest.split("?", 1)[0].split("#", 1)[0]
    if not (sep and protocol and address):
        return "not of the form <protocol>/<address>"
    if protocol == "unixsock-stream":
        return None if not any(c.isspace() for c in address) else "a path with white space"
    if protocol not in HOST_PORT_PROTOCOLS:
        return f"unknown protocol {protocol!r}"
    host, colon, port = address.rpartition(":")
    if not (colon and _HOST.fullmatch(host)):
        return "no <host>:<port> address"
    if not (port.isdigit() and 1 <= int(port) <= 65535):
        return f"port {port!r} not in 1..65535"
    return None
