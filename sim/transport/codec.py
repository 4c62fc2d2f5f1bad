"""Key expressions and payloads of the zenoh transport.

Keys, under the run prefix ``ltv/<run>``:

``ltv/<run>/<agent>/state``
    Plant to agent: the measured state ``x_i(t_k)``.
``ltv/<run>/<agent>/input``
    Agent to plant: the input ``u_i(t_k)`` to hold over ``[t_k, t_{k+1})``.
``ltv/<run>/<group>/theta``
    The messages of Algorithm 1, and only those: one put per triggered theta update.
``ltv/<run>/<name>/alive``
    A liveliness token per process (agents and the plant).
``ltv/<run>/<name>/ready``, ``ltv/<run>/start``, ``ltv/<run>/plant/end``
    The warm-up handshake, the start of the clock, and the end of the run.

Payloads are CDR, little endian (the encapsulation header ``00 01 00 00``), as ROS 2 writes
them, so that ``zenoh-bridge-ros2dds`` maps them to ROS 2 topics:

- theta: ``geometry_msgs/msg/Point`` (three ``float64``: x, y, z), 28 bytes;
- state and input: ``std_msgs/msg/Float64MultiArray`` with an empty layout (``dim`` empty,
  ``data_offset`` 0) and the vector in ``data``.

The attachment of every put is a UTF-8 JSON object: ``sender``, ``seq`` (the sender's
sequence number on that key, from 0), ``step`` (the sampling index ``k``), ``stamp`` (the
sender's wall clock at the put, seconds since the epoch), and per key the fields listed in
``docs/transport.md``.
"""

from __future__ import annotations

import json
import re
import struct
from typing import Any

import numpy as np

from ltv_mpc.errors import bad_value
from ltv_mpc.models.base import FloatArray

#: CDR encapsulation header: representation CDR_LE, options 0.
CDR_LE = b"\x00\x01\x00\x00"

_RUN_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


def agent_name(index: int) -> str:
    """The key segment of agent ``index`` (``agent0``, ``agent1``, ...)."""
    return f"agent{int(index)}"


def group_name(index: int = 0) -> str:
    """The key segment of group ``index`` (one group, ``group0``, for now)."""
    return f"group{int(index)}"


class Keys:
    """The key expressions of one run.

    Parameters
    ----------
    run
        The run id: letters, digits and ``_.-`` (it is one key segment).
    """

    def __init__(self, run: str) -> None:
        if not isinstance(run, str) or not _RUN_ID.match(run):
            raise bad_value("run", run, "1-64 letters, digits or _.- (one key segment)")
        self.run = run
        self.prefix = f"ltv/{run}"

    def state(self, agent: int) -> str:
        """``ltv/<run>/<agent>/state``."""
        return f"{self.prefix}/{agent_name(agent)}/state"

    def input(self, agent: int) -> str:
        """``ltv/<run>/<agent>/input``."""
        return f"{self.prefix}/{agent_name(agent)}/input"

    def theta(self, group: int = 0) -> str:
        """``ltv/<run>/<group>/theta``."""
        return f"{self.prefix}/{group_name(group)}/theta"

    def alive(self, name: str) -> str:
        """Liveliness token of process ``name`` (``agent0``, ..., ``plant``)."""
        return f"{self.prefix}/{name}/alive"

    def ready(self, name: str) -> str:
        """Where process ``name`` says it has warmed up."""
        return f"{self.prefix}/{name}/ready"

    @property
    def start(self) -> str:
        """Where the launcher puts the start of the clock."""
        return f"{self.prefix}/start"

    @property
    def end(self) -> str:
        """Where the plant puts the end of the run."""
        return f"{self.prefix}/plant/end"

    @property
    def all_alive(self) -> str:
        """Every liveliness token of the run."""
        return f"{self.prefix}/*/alive"


def name_in(key: str) -> str:
    """The process segment of ``ltv/<run>/<name>/<topic>``."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != "ltv":
        raise bad_value("key", key, "ltv/<run>/<name>/<topic>")
    return parts[2]


def encode_point(theta: FloatArray | tuple[float, float, float]) -> bytes:
    """``geometry_msgs/msg/Point`` in CDR little endian: header and three float64 (28 bytes)."""
    x, y, z = (float(v) for v in theta)
    return CDR_LE + struct.pack("<3d", x, y, z)


def decode_point(payload: bytes) -> tuple[float, float, float]:
    """Inverse of :func:`encode_point`."""
    if len(payload) != 28 or payload[:4] != CDR_LE:
        raise bad_value("theta payload", payload[:8], "28 bytes of CDR_LE geometry_msgs/Point")
    x, y, z = struct.unpack_from("<3d", payload, 4)
    return (x, y, z)


def encode_vector(values: FloatArray) -> bytes:
    """``std_msgs/msg/Float64MultiArray`` (empty layout) in CDR little endian.

    After the header: ``layout.dim`` (uint32 length 0), ``layout.data_offset`` (uint32 0),
    ``data`` (uint32 length, then float64 aligned to 8 bytes from the end of the header).
    """
    v = np.ascontiguousarray(values, dtype="<f8").ravel()
    body = struct.pack("<III", 0, 0, v.size) + b"\x00" * 4  # 12 bytes, padded to 16
    return CDR_LE + body + v.tobytes()


def decode_vector(payload: bytes) -> FloatArray:
    """Inverse of :func:`encode_vector`, shape (n,)."""
    if len(payload) < 20 or payload[:4] != CDR_LE:
        raise bad_value("vector payload", payload[:8], "CDR_LE std_msgs/Float64MultiArray")
    n_dim, _offset, n = struct.unpack_from("<III", payload, 4)
    if n_dim != 0 or len(payload) != 20 + 8 * n:
        raise bad_value("vector payload", payload[:24], "an empty layout and n float64")
    return np.frombuffer(payload, dtype="<f8", count=n, offset=20).astype(float)


def encode_attachment(fields: dict[str, Any]) -> bytes:
    """The attachment of a put: compact UTF-8 JSON."""
    return json.dumps(fields, separators=(",", ":")).encode()


def decode_attachment(raw: bytes | None) -> dict[str, Any]:
    """Inverse of :func:`encode_attachment` (``{}`` for no attachment)."""
    if not raw:
        return {}
    value = json.loads(bytes(raw).decode())
    if not isinstance(value, dict):
        raise bad_value("attachment", raw[:40], "a JSON object")
    return value
