"""How a caller finds the ``~/status``, ``~/path`` and ``~/controls`` of its own request.

The node answers ``~/plan`` with the plan only (nav_msgs/srv/GetPlan), then publishes
the plan's path, controls and status on the three topics that every caller shares.
Several callers may send requests that look alike (same stamps, same poses), so the
status carries a key of the request and digests of the messages it belongs to, as
DiagnosticStatus key/values (standard message types only):

``request_sequence``
    the rmw sequence number of the request (from the request header on the service
    side; on the client side the number ``send_request`` returned).  Counted per
    client: the n-th call of every client has the same number.
``request_digest``
    :func:`request_digest` of the request as the node received it (start, goal,
    tolerance).
``path_digest``, ``controls_digest``
    :func:`message_digest` of the ``~/path`` and ``~/controls`` messages published for
    the request; ``path_digest`` is also the digest of the service response's plan
    (the same message).

A caller knows its sequence number, its request and the response it got, so it takes
the status whose ``request_sequence``, ``request_digest`` and ``path_digest`` are its
own, then the path and controls named by the status's digests.  Two statuses can only
match the same caller if two clients sent byte-identical requests as the same n-th call
and got byte-identical plans; then path, controls and outcome are identical too and
only ``request_id``, ``mcap_file`` and timings may differ.  A caller that sees more
than one matching status does not guess: :class:`AmbiguousReply`.

A digest is the first 128 bits of SHA-256 over the message's CDR bytes as
:func:`vi_planner.runlog.runlog.encode` writes them (the bytes the node publishes), in hex.
"""
from __future__ import annotations

import hashlib
from collections.abc import Iterable
from typing import Any

from vi_planner import runlog
from vi_planner.ros.messages import status_values

REQUEST_SEQUENCE = "request_sequence"
REQUEST_DIGEST = "request_digest"
PATH_DIGEST = "path_digest"
CONTROLS_DIGEST = "controls_digest"
#: The status keys this module adds, in the order the node writes them.
KEYS = (REQUEST_SEQUENCE, REQUEST_DIGEST, PATH_DIGEST, CONTROLS_DIGEST)


class PairingError(RuntimeError):
    """The status (or path, controls) of a request cannot be told for sure."""


class AmbiguousReply(PairingError):
    """More than one status matches the caller's request key."""


def _cdr(msg: Any) -> bytes:
    data = runlog.encode(msg)
    if data is None:  # a type the fast encoder does not know
        from rclpy.serialization import serialize_message

        data = serialize_message(msg)
    return data


def message_digest(msg: Any, data: bytes | None = None) -> str:
    """Digest of one message (``data``: its CDR bytes by runlog.encode, if at hand)."""
    return hashlib.sha256(_cdr(msg) if data is None else data).hexdigest()[:32]


def request_digest(request: Any) -> str:
    """Digest of a GetPlan request: its start and goal poses and its tolerance."""
    h = hashlib.sha256()
    for pose in (request.start, request.goal):
        data = _cdr(pose)
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)
    h.update(repr(float(request.tolerance)).encode())
    return h.hexdigest()[:32]


def matching_statuses(statuses: Iterable[Any], sequence: int, req_digest: str, plan_digest: str) -> list:
    """The statuses whose key is (sequence, req_digest, plan_digest)."""
    want = (str(sequence), req_digest, plan_digest)
    out = []
    for s in statuses:
        v = status_values(s)
        if (v.get(REQUEST_SEQUENCE), v.get(REQUEST_DIGEST), v.get(PATH_DIGEST)) == want:
            out.append(s)
    return out
