"""MAVLink FTP (FILE_TRANSFER_PROTOCOL): refused at once.

simvehicle has no file system, so it answers every MAVFTP request with a NAK "unknown
command" and does not advertise MAV_PROTOCOL_CAPABILITY_FTP in AUTOPILOT_VERSION. Why a NAK
rather than silence: MAVProxy 1.8 asks for ``@PARAM/param.pck`` over MAVFTP whatever the
capability bits say (its param module keys only on its ``param_ftp`` setting and on its ftp
module being loaded), and falls back to PARAM_REQUEST_LIST only once that request failed;
unanswered, that is a dozen retries later, answered with a NAK it is one round trip. Clients
that do key on the capability bit (QGroundControl) never try. Serving ArduPilot's packed
parameter file instead would add a second way to the same parameters for no client that
lacks the first.
"""

from __future__ import annotations

import struct

# The 12-byte header at the start of the payload (MAVLink FTP specification).
_HEADER = struct.Struct("<HBBBBBxI")
PAYLOAD_BYTES = 251
OP_NAK = 129
ERR_UNKNOWN_COMMAND = 7


def refusal(request_payload) -> list[int]:
    """The payload of the NAK answering ``request_payload`` (a FILE_TRANSFER_PROTOCOL
    payload: 251 byte values, or fewer if the frame was cut): the request's sequence number
    plus one, its session and opcode, error "unknown command"."""
    head = bytes(bytearray(request_payload[:_HEADER.size])).ljust(_HEADER.size, b"\0")
    seq, session, opcode, _size, _req, _burst, _offset = _HEADER.unpack(head)
    reply = _HEADER.pack((seq + 1) & 0xFFFF, session, OP_NAK, 1, opcode, 0, 0) + bytes([ERR_UNKNOWN_COMMAND])
    return list(reply.ljust(PAYLOAD_BYTES, b"\0"))
