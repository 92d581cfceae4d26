"""A long-running signed sender stays acceptable to a peer that starts later."""

import io

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from agent.vehicle.link import ClockedMAVLink, signing_timestamp

KEY = bytes(range(32))
TWO_MINUTES = 2 * 60 * 100_000  # in signing-timestamp units of 10 us


def _sender(cls):
    out = io.BytesIO()
    mav = cls(out, srcSystem=1, srcComponent=1)
    mav.signing.secret_key = KEY
    mav.signing.sign_outgoing = True
    # what pymavlink's own counter reaches after a long quiet run: far behind the clock
    mav.signing.timestamp = signing_timestamp() - TWO_MINUTES
    mav.heartbeat_send(2, 3, 0, 0, 4)
    return out.getvalue()


def _fresh_peer_accepts(frame: bytes) -> bool:
    peer = mavlink2.MAVLink(io.BytesIO(), srcSystem=245, srcComponent=190)
    peer.signing.secret_key = KEY
    peer.signing.timestamp = signing_timestamp()  # a peer started just now
    try:
        msgs = peer.parse_buffer(frame) or []
    except mavlink2.MAVError:  # pymavlink raises "Invalid signature" for a refused frame
        return False
    return any(m.get_type() == "HEARTBEAT" for m in msgs)


def test_plain_pymavlink_sender_falls_behind_and_is_refused():
    assert not _fresh_peer_accepts(_sender(mavlink2.MAVLink))


def test_clocked_sender_is_accepted_by_a_peer_started_later():
    assert _fresh_peer_accepts(_sender(ClockedMAVLink))
