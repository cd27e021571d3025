"""The places where vi_planner needs more of rclpy than its public API gives.

Each function names the rclpy internal it relies on and fails with
:class:`UnsupportedRclpy` (never silently wrong) when an rclpy version lays it out
differently; test/test_pairing.py checks every one against the installed rclpy with
real nodes.

The request's sequence number is the rmw request id's ``sequence_number``: the client's
``send_request`` returns it and the service receives it in the request header (and
hands it back to ``send_response``).  rclpy keeps it on the service side (the header is
public) but not on the client side, where ``Client.call_async`` only stores it as the
key of ``Client._pending_requests``.  (The other half of the rmw request id, the
client's writer GUID, is not exposed by rclpy's Python bindings on either side.)
"""
from __future__ import annotations

from typing import Any


class UnsupportedRclpy(RuntimeError):
    """This rclpy does not have the internal that a vi_planner feature relies on."""


def request_sequence_number(header: Any) -> int:
    """Sequence number of the request a service is answering.

    ``header`` is what the executor passes to ``Service.send_response``: an
    ``rmw_request_id_t``, or an ``rmw_service_info_t`` holding one as ``request_id``."""
    request_id = getattr(header, "request_id", header)
    seq = getattr(request_id, "sequence_number", None)
    if not isinstance(seq, int):
        raise UnsupportedRclpy(f"a service request header ({type(header).__name__}) without a sequence_number")
    return seq


def call_async_with_sequence_number(client: Any, request: Any) -> tuple[Any, int]:
    """``client.call_async(request)`` and the sequence number of the request sent.

    Reads ``Client._pending_requests`` (sequence number -> future), which call_async
    fills before it returns.  The caller must not spin the client's executor in another
    thread meanwhile (the future could complete and leave the table first)."""
    pending = getattr(client, "_pending_requests", None)
    if not isinstance(pending, dict):
        raise UnsupportedRclpy("rclpy.client.Client has no _pending_requests table")
    future = client.call_async(request)
    for seq, f in list(pending.items()):
        if f is future:
            return future, int(seq)
    raise UnsupportedRclpy("the request's future is not in rclpy.client.Client._pending_requests")
