"""The swarm log's lines: what json.dumps of {"t", "key", "payload"} writes, the payload's own
bytes spliced in; a payload that would break a line is written as our encoder writes it."""

from __future__ import annotations

import json
import time

from agent.bus import keys
from agent.bus import payloads as p
from groundstation.record import SwarmLog
from groundstation.recording import _swarm_series

S = "logtest"


def _state(uav_id: int, seq: int) -> p.UavState:
    return p.UavState(id=uav_id, seq=seq, stamp_s=time.time(), pos_ned_m=(1.5 * seq, -2.25, -10.0),
                      vel_ned_mps=(0.1, 0.0, 0.0), mode="formation", neighbours=(4,), revisions={"gains": 4},
                      global_position=p.GeoPoint(lat_deg=47.1, lon_deg=8.2, alt_amsl_m=500.0))


def _old_line(t: float, key: str, obj) -> str:
    """The line as the recorder wrote it before it spliced the bytes in."""
    return json.dumps({"t": t, "key": key, "payload": json.loads(p.encode(obj))},
                      separators=(",", ":"), allow_nan=False) + "\n"


def test_lines_are_what_json_dumps_writes(tmp_path):
    path = tmp_path / "swarm.jsonl"
    log = SwarmLog(path)
    objs = [_state(2, 1), _state(3, 2),
            p.UavStats(id=2, stamp_s=time.time(), period_s=0.1, links=(p.LinkStat(peer_id=3, used=5),)),
            p.FormationSetting(offsets_ned_m=((0.0, 0.0), (-2.0, 2.0), (-2.0, -2.0)), shape="v", spacing_m=2.0),
            p.IntruderTrack(name="hawk", pos_ned_m=(50, 0, -10), vel_ned_mps=(-5, 0, 0), radius_m=1.0, stamp_s=1.0)]
    expected = []
    for obj in objs:
        key, data, t = p.key_for(S, obj), p.encode(obj), time.time()
        log.on_payload(key, p.decode(key, data), data, t)
        expected.append(_old_line(t, key, obj))
    log.file.close()
    assert path.read_text() == "".join(expected)


def test_a_payload_with_a_line_break_or_non_ascii_text_is_written_as_our_encoder_writes_it(tmp_path):
    path = tmp_path / "swarm.jsonl"
    log = SwarmLog(path)
    key = keys.state_key(S, 2)
    spaced = b'{"v": 1, "type": "state", "sender": "2", "id": 2, "seq": 7,\r\n "stamp_s": 1.0, "vel_ned_mps": [0, 0, 0]}'
    unicode = p.encode(p.UavState(id=2, seq=8, stamp_s=1.0, vel_ned_mps=(0, 0, 0), flight_mode="GUIDED")).replace(
        b"GUIDED", "GUIDED\u2028".encode())
    compact_foreign = b'{"v":1,"type":"state","sender":"2","id":2,"seq":9,"stamp_s":1.0,"vel_ned_mps":[0,0,0]}'
    for data in (spaced, unicode, compact_foreign):
        log.on_payload(key, p.decode(key, data), data, 5.0)
    log.file.close()
    lines = path.read_text().splitlines()
    assert lines[:2] == [_old_line(5.0, key, p.decode(key, d)).rstrip("\n") for d in (spaced, unicode)]
    assert json.loads(lines[2])["payload"] == json.loads(compact_foreign)  # as it came
    series = _swarm_series(path)  # the plots read every one, an omitted mode as its default
    assert series.bad_lines == 0 and series.modes[2][1] == ["idle"] * 3
