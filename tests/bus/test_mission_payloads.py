"""The mission query's payloads: what a ground station asks an agent, what the agent answers."""

from __future__ import annotations

import json
import math

import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.bus import keys
from agent.bus.payloads import (
    MAX_MISSION_ITEMS, MissionItemPayload, MissionReply, MissionRequest, PayloadError, decode, encode, key_for,
)
from agent.mission_service import items_from_payload, items_to_payload
from agent.vehicle.mission import MissionItem, differences
from tests.security.test_fuzz_payloads import mutate_fields

SWARM = "s"
KEY = keys.mission_key(SWARM, 2)
ITEM = MissionItem(frame=3, command=16, param1=0.0, param2=2.0, param3=0.0, param4=math.nan,
                   x=-353632610, y=1491652300, z=10.0)


def test_the_mission_key_is_the_uavs_own_and_no_wildcard_of_the_others_takes_it():
    assert keys.parse_key(KEY) == keys.ParsedKey(SWARM, "mission", uav_id=2)
    mission = zenoh.KeyExpr(KEY)
    for wildcard in (keys.all_states(SWARM), keys.all_stats(SWARM), keys.all_presence(SWARM), keys.all_cmds(SWARM)):
        assert not zenoh.KeyExpr(wildcard).intersects(mission), wildcard


def test_a_request_and_a_reply_go_on_the_uavs_mission_key_and_back():
    request = MissionRequest(id=2, op="upload", items=items_to_payload([ITEM, ITEM]), home=(-35.36, 149.16, 584.0))
    assert key_for(SWARM, request) == KEY
    assert decode(KEY, encode(request), MissionRequest) == request
    reply = MissionReply(id=2, op="download", ok=True, count=2, items=request.items, home=request.home)
    assert decode(KEY, encode(reply), MissionReply) == reply
    # NaN (a PX4 "keep heading") rides as null and comes back as NaN
    assert request.items[0].param4 is None
    back = items_from_payload(request.items)
    assert differences([ITEM, ITEM], back) == [] and math.isnan(back[0].param4)


def test_a_mission_key_needs_to_be_told_which_of_its_two_types_it_reads():
    data = encode(MissionRequest(id=2, op="clear"))
    with pytest.raises(PayloadError, match="mission requests and replies only"):
        decode(KEY, data)
    with pytest.raises(PayloadError, match="does not belong on key"):
        decode(KEY, data, MissionReply)


@pytest.mark.parametrize("fields, says", [
    ({"op": "upload"}, "an upload needs at least one item"),
    ({"op": "clear", "items": [{"frame": 3, "command": 16, "param1": 0, "param2": 0, "param3": 0,
                                "param4": 0, "x": 0, "y": 0, "z": 0}]}, "carries no items"),
    ({"op": "erase"}, "not one of upload, download, clear"),
    ({"op": "download", "id": 3}, "request for UAV 3 does not belong"),
    ({"op": "upload", "home": [95.0, 0.0, 0.0], "items": [{"frame": 3, "command": 16, "param1": 0,
      "param2": 0, "param3": 0, "param4": 0, "x": 0, "y": 0, "z": 0}]}, "latitude must be in"),
    ({"op": "upload", "items": [{"frame": 3, "command": 16, "param1": 0, "param2": 0, "param3": 0,
                                 "x": 0, "y": 0, "z": 0}]}, "missing field"),  # a parameter left out is not NaN
    ({"op": "upload", "items": [{"frame": 3, "command": 16, "param1": 0, "param2": 0, "param3": 0,
                                 "param4": 0, "x": 2**31, "y": 0, "z": 0}]}, "must be <="),
])
def test_bad_requests_are_refused_naming_the_field(fields, says):
    data = json.dumps({"v": 1, "type": "mission_request", "sender": "gs", "id": 2, **fields}).encode()
    with pytest.raises(PayloadError, match=says):
        decode(KEY, data, MissionRequest)


def test_a_request_holds_at_most_the_items_the_bus_carries():
    items = items_to_payload([ITEM]) * (MAX_MISSION_ITEMS + 1)
    with pytest.raises(PayloadError, match=f"more than {MAX_MISSION_ITEMS} items"):
        MissionRequest(id=2, op="upload", items=items)
    # the largest one fits in a payload
    assert decode(KEY, encode(MissionRequest(id=2, op="upload", items=items[:-1])), MissionRequest)


SEED = json.loads(encode(MissionRequest(id=2, op="upload", items=items_to_payload([ITEM]), home=(1.0, 2.0, 3.0))))
ITEM_SEED = SEED["items"][0]


@st.composite
def mutated_requests(draw) -> bytes:
    message, item = mutate_fields(draw, SEED), mutate_fields(draw, ITEM_SEED)
    message["items"] = [item] if "items" in message else draw(st.sampled_from([[], [item, item]]))
    return json.dumps(message).encode()  # allow_nan: NaN and Infinity tokens reach decode


@settings(max_examples=400, derandomize=True, database=None, deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(mutated_requests(), mutated_requests(), st.binary(max_size=200)))
def test_decode_returns_a_valid_request_or_raises_payload_error_only(data):
    try:
        obj = decode(KEY, data, MissionRequest)
    except PayloadError:
        return
    assert isinstance(obj, MissionRequest) and obj.id == 2
    assert decode(KEY, encode(obj), MissionRequest) == obj
    assert all(isinstance(it, MissionItemPayload) for it in obj.items)
