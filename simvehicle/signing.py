"""MAVLink 2 signing on the intake side.

pymavlink's ``check_signature`` moves a stream's replay window to a frame's timestamp before
it has checked the frame's signature, so one forged frame with a far-future timestamp would
lock the real sender out. :class:`VerifyingParser` checks the signature first.
"""

from __future__ import annotations

import hashlib

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

SIGNATURE_LEN = 6


class VerifyingParser(mavlink2.MAVLink):
    """A pymavlink parser whose replay window only moves for correctly signed frames."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        digest = hashlib.sha256(self.signing.secret_key + bytes(msgbuf[:-SIGNATURE_LEN])).digest()
        if digest[:SIGNATURE_LEN] != bytes(msgbuf[-SIGNATURE_LEN:]):
            return False
        return super().check_signature(msgbuf, srcSystem, srcComponent)
