"""Payloads: every type survives encode/decode unchanged; anything malformed is a PayloadError."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.bus import keys
from agent.bus import payloads as p
from agent.errors import AgentError

S = "test"
coord = st.floats(-1e6, 1e6, allow_nan=False)
vec3 = st.tuples(coord, coord, coord)
ids = st.integers(1, keys.MAX_UAV_ID)
names = st.from_regex(r"[A-Za-z0-9][A-Za-z0-9_-]{0,20}", fullmatch=True)
prob = st.floats(0.0, 1.0)
pos = st.floats(1e-6, 1e4)
revision = st.integers(0, 2**63 - 1)
stamp = st.floats(0.0, 4e9)
percentile = st.none() | st.floats(0.0, 1e4)


def _vectors(min_size: int, max_size: int):
    return st.integers(2, 3).flatmap(
        lambda d: st.lists(st.tuples(*[coord] * d), min_size=min_size, max_size=max_size)
    )


geo_points = st.builds(p.GeoPoint, lat_deg=st.floats(-90.0, 90.0), lon_deg=st.floats(-180.0, 180.0),
                       alt_amsl_m=st.floats(*p.ALT_AMSL_RANGE_M))


@st.composite
def states(draw):
    uav_id = draw(ids)
    return p.UavState(
        id=uav_id,
        seq=draw(st.integers(0, 2**40)),
        stamp_s=draw(stamp),
        pos_ned_m=draw(st.none() | vec3),
        vel_ned_mps=draw(vec3),
        global_position=draw(st.none() | geo_points),
        home=draw(st.none() | geo_points),
        relative_alt_m=draw(st.none() | st.floats(-1e4, 1e4)),
        gps_fix_type=draw(st.none() | st.integers(0, p.GPS_FIX_TYPE_MAX)),
        ekf_ready=draw(st.none() | st.booleans()),
        mode=draw(st.sampled_from(p.CONTROLLER_MODES)),
        armed=draw(st.booleans()),
        flight_mode=draw(st.text(max_size=32)),
        autopilot=draw(st.sampled_from(p.AUTOPILOTS)),
        healthy=draw(st.booleans()),
        neighbours=draw(st.lists(ids.filter(lambda i: i != uav_id), max_size=10)),
        revisions=draw(st.dictionaries(st.sampled_from(keys.SETTING_KINDS), revision)),
    )


@st.composite
def stats(draw):
    peers = draw(st.lists(ids, unique=True, max_size=8))
    count = st.integers(0, 10**9)
    return p.UavStats(
        id=draw(ids),
        stamp_s=draw(stamp),
        period_s=draw(pos),
        steps=draw(count),
        missed_deadlines=draw(count),
        loop_latency_p50_ms=draw(percentile),
        loop_latency_p99_ms=draw(percentile),
        neighbour_age_p50_s=draw(percentile),
        neighbour_age_p99_s=draw(percentile),
        bad_payloads=draw(count),
        bus_shed=draw(count),
        rejected_settings=draw(count),
        last_rejection=draw(st.text(max_size=100)),
        vehicle_link_up=draw(st.booleans()),
        links=[p.LinkStat(peer_id=i, used=draw(count), stale=draw(count), dropped=draw(count)) for i in peers],
    )


tracks = st.builds(
    p.IntruderTrack, name=names, pos_ned_m=vec3, vel_ned_mps=vec3, radius_m=st.floats(0, 100), stamp_s=stamp, sender=names
)


@st.composite
def topologies(draw):
    n = draw(st.integers(2, 30))
    pairs = draw(st.lists(st.tuples(st.integers(1, n), st.integers(1, n)).filter(lambda e: e[0] != e[1]), max_size=40))
    unique = list({(min(a, b), max(a, b)): (a, b) for a, b in pairs}.values())
    return p.TopologySetting(n=n, edges=unique, name=draw(names), revision=draw(revision))


settings_ = st.one_of(
    st.builds(p.OriginSetting, lat_deg=st.floats(-90, 90), lon_deg=st.floats(-180, 180), alt_m=coord, revision=revision),
    st.builds(
        p.FormationSetting,
        offsets_ned_m=_vectors(1, 30),
        shape=names,
        spacing_m=st.none() | pos,
        heading_deg=st.floats(-360, 360),
        alt_m=st.none() | coord,
        revision=revision,
        sender=names,
    ),
    topologies(),
    st.builds(p.GainsSetting, k1=coord, k2=coord, sigma_s=pos, revision=revision),
    st.builds(
        p.AvoidanceSetting,
        c_m=pos, c0_m=pos, accel_mps2=pos, phi_a=prob, phi_p=prob, phi_n=prob,
        hysteresis_m=st.floats(0, 100), sense_radius_m=pos, body_radius_m=pos,
        sensing_range_m=st.none() | pos, revision=revision,
    ),
    st.builds(
        p.LinksSetting,
        loss_p=prob,
        burst=st.none() | st.builds(p.BurstSetting, p_good_bad=prob, p_bad_good=prob, loss_good=prob, loss_bad=prob),
        schedule=st.sampled_from(p.LINK_SCHEDULES),
        interval_slots=st.integers(1, 100),
        kappa_slots=st.integers(0, 100),
        range_m=st.none() | pos,
        delay_s=st.floats(0, 10),
        seed=st.integers(0, 2**63 - 1),
        slot_s=st.none() | pos,
        revision=revision,
    ),
    st.builds(p.RouteSetting, waypoints_ned_m=_vectors(0, 50), speed_mps=st.floats(0, 50), revision=revision),
    st.builds(
        p.FlightSetting,
        action=st.sampled_from(p.FLIGHT_ACTIONS).filter(lambda a: a != "takeoff"),
        ids=st.lists(ids, unique=True, max_size=10),
        revision=revision,
    ),
)

payloads = st.one_of(states(), stats(), tracks, settings_)


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(obj=payloads)
def test_every_payload_round_trips(obj):
    key = p.key_for(S, obj)
    data = p.encode(obj)
    back = p.decode(key, data)
    assert back == obj
    assert type(back) is type(obj)
    assert p.encode(back) == data
    msg = json.loads(data)
    assert msg["v"] == p.WIRE_VERSION
    assert msg["type"] == (obj.KIND if isinstance(obj, p._Setting) else obj.TYPE)


def test_local_construction_canonicalises_numpy_and_lists():
    state = p.UavState(
        id=2, seq=np.int64(5), stamp_s=1.0, pos_ned_m=np.array([1, 2, 3]), vel_ned_mps=[0.5, 0, 0], neighbours=[1, 3]
    )
    assert state.pos_ned_m == (1.0, 2.0, 3.0) and all(type(c) is float for c in state.pos_ned_m)
    assert state.neighbours == (1, 3) and type(state.seq) is int
    stats_ = p.UavStats(id=2, stamp_s=1.0, period_s=0.1, loop_latency_p50_ms=math.nan)
    assert stats_.loop_latency_p50_ms is None  # an empty rolling window's NaN means "no sample"
    topo = p.TopologySetting(n=3, edges=[(3, 1), (2, 1)])
    assert topo.edges == ((1, 3), (1, 2))


def test_revision_defaults_to_issue_time_and_orders():
    a = p.GainsSetting(k1=0.4, k2=0.5, sigma_s=0.1)
    b = p.GainsSetting(k1=0.4, k2=0.5, sigma_s=0.1)
    assert b.revision >= a.revision > 0


def _state_bytes(**override) -> bytes:
    msg = json.loads(p.encode(p.UavState(id=4, seq=1, stamp_s=10.0, pos_ned_m=[0, 0, -5], vel_ned_mps=[1, 0, 0])))
    msg.update(override)
    return json.dumps(msg).encode()


STATE_KEY = keys.state_key(S, 4)


@pytest.mark.parametrize(
    ("data", "why"),
    [
        (b"", "JSON"),
        (b"\xff\xfe", "JSON"),
        (b"[1, 2]", "object"),
        (b'{"v": 1, "v": 1}', "JSON"),
        (_state_bytes(v=2), "version"),
        (_state_bytes(v="1"), "version"),
        (_state_bytes(v=True), "version"),
        (_state_bytes(type="stats"), "type"),
        (_state_bytes(type="nope"), "type"),
        (_state_bytes(sender="5"), "sender"),
        (_state_bytes(id=5, sender="5"), "match key"),
        (_state_bytes(pos_ned_m=[0, 0]), "3 items"),
        (_state_bytes(pos_ned_m=[0, 0, 0, 0]), "3 items"),
        (_state_bytes(pos_ned_m="000"), "list"),
        (_state_bytes(global_position={"lat_deg": -90.5, "lon_deg": 0, "alt_amsl_m": 0}), ">= -90"),
        (_state_bytes(global_position={"lat_deg": 0, "lon_deg": 180.5, "alt_amsl_m": 0}), "<= 180"),
        (_state_bytes(global_position={"lat_deg": 0, "lon_deg": 0}), "missing field"),
        (_state_bytes(global_position={"lat_deg": 0, "lon_deg": 0, "alt_amsl_m": 0, "x": 1}), "unknown field"),
        (_state_bytes(global_position=[0, 0, 0]), "object"),
        (_state_bytes(home={"lat_deg": 0, "lon_deg": 0, "alt_amsl_m": 1e6}), "<= 100000"),
        (_state_bytes(home={"lat_deg": "0", "lon_deg": 0, "alt_amsl_m": 0}), "number"),
        (_state_bytes(gps_fix_type=9), "<= 8"),
        (_state_bytes(gps_fix_type=3.0), "integer"),
        (_state_bytes(ekf_ready=1), "true or false"),
        (_state_bytes(relative_alt_m=True), "number"),
        (_state_bytes(vel_ned_mps=[0, None, 0]), "number"),
        (_state_bytes(seq=1.5), "integer"),
        (_state_bytes(seq=-1), ">= 0"),
        (_state_bytes(seq=2**63), "64-bit"),
        (_state_bytes(armed=1), "true or false"),
        (_state_bytes(stamp_s=True), "number"),
        (_state_bytes(mode="cruise"), "not one of"),
        (_state_bytes(neighbours=[4]), "own id"),
        (_state_bytes(neighbours=[0]), "UAV id"),
        (_state_bytes(revisions={"speed": 1}), "not one of"),
        (_state_bytes(extra=1), "unknown field"),
        (_state_bytes(flight_mode="x" * 33), "longer"),
        (_state_bytes().replace(b'"stamp_s": 10.0', b'"stamp_s": NaN'), "NaN"),
        (_state_bytes().replace(b'"stamp_s": 10.0', b'"stamp_s": Infinity'), "Infinity"),
        # a number too large for a float reads as inf: refused by every kind of field it can be in
        (_state_bytes().replace(b'"stamp_s": 10.0', b'"stamp_s": 1e999'), "stamp_s: must be finite"),
        (_state_bytes().replace(b'"stamp_s": 10.0', b'"stamp_s": -1e999'), "stamp_s: must be finite"),
        (_state_bytes().replace(b'"pos_ned_m": [0.0, 0.0, -5.0]', b'"pos_ned_m": [0.0, 1e999, -5.0]'),
         r"pos_ned_m\[1\]: must be finite"),
        (_state_bytes(relative_alt_m=1.5).replace(b'1.5', b'1e999'), "relative_alt_m: must be finite"),
        (_state_bytes().replace(b'"seq": 1', b'"seq": 1e999'), "seq: expected an integer"),
        (_state_bytes(revisions={"origin": 1.5}).replace(b'1.5', b'1e999'), "expected an integer"),
        (_state_bytes(global_position={"lat_deg": 1.5, "lon_deg": 8.0, "alt_amsl_m": 400.0}).replace(
            b'1.5', b'1e999'), "lat_deg: must be finite"),
        (b"[" * 100_000 + b"]" * 100_000, "JSON"),
    ],
)
def test_malformed_states_are_refused(data, why):
    with pytest.raises(p.PayloadError, match=why):
        p.decode(STATE_KEY, data)


def test_missing_fields_are_refused():
    msg = json.loads(_state_bytes())
    del msg["vel_ned_mps"]
    with pytest.raises(p.PayloadError, match="missing field"):
        p.decode(STATE_KEY, json.dumps(msg).encode())


def test_oversize_payload_is_refused_unread():
    big = b" " * (p.MAX_PAYLOAD_BYTES + 1)
    with pytest.raises(p.PayloadError, match="limit"):
        p.decode(STATE_KEY, big)
    offsets = [[float(i), 0.0, 0.0] for i in range(keys.MAX_UAV_ID)]
    assert len(p.encode(p.FormationSetting(offsets_ned_m=offsets))) < p.MAX_PAYLOAD_BYTES


def test_key_mismatches_are_refused():
    gains = p.encode(p.GainsSetting(k1=0.4, k2=0.5, sigma_s=0.1))
    with pytest.raises(p.PayloadError, match="does not belong"):
        p.decode(keys.cmd_key(S, "avoidance"), gains)
    with pytest.raises(p.PayloadError, match="does not belong"):
        p.decode(STATE_KEY, gains)
    track = p.encode(p.IntruderTrack(name="a", pos_ned_m=[0, 0, 0], vel_ned_mps=[0, 0, 0], stamp_s=1.0))
    with pytest.raises(p.PayloadError, match="does not match"):
        p.decode(keys.intruder_key(S, "b"), track)
    with pytest.raises(p.PayloadError, match="no payload"):
        p.decode(keys.presence_key(S, 4), _state_bytes())
    with pytest.raises(p.PayloadError, match="not a swarm bus key"):
        p.decode("some/other/key", _state_bytes())


@pytest.mark.parametrize(
    ("build", "why"),
    [
        (lambda: p.FormationSetting(offsets_ned_m=[]), "at least 1"),
        (lambda: p.FormationSetting(offsets_ned_m=[[0, 0], [1, 1, 1]]), "same dimension"),
        (lambda: p.FormationSetting(offsets_ned_m=[[0.0]]), "2 or 3"),
        (lambda: p.FormationSetting(offsets_ned_m=[[0, 0]] * (keys.MAX_UAV_ID + 1)), "more than"),
        (lambda: p.TopologySetting(n=3, edges=[(1, 1)]), "self-loop"),
        (lambda: p.TopologySetting(n=3, edges=[(1, 4)]), "beyond n"),
        (lambda: p.TopologySetting(n=3, edges=[(1, 2), (2, 1)]), "duplicate"),
        (lambda: p.TopologySetting(n=3, edges=[(1, 2, 3)]), "2 items"),
        (lambda: p.GainsSetting(k1=0.4, k2=0.5, sigma_s=0.0), "> 0"),
        (lambda: p.GainsSetting(k1=math.inf, k2=0.5, sigma_s=0.1), "finite"),
        (lambda: p.OriginSetting(lat_deg=91.0, lon_deg=0.0, alt_m=0.0), "<= 90"),
        (lambda: p.LinksSetting(loss_p=1.5), "<= 1"),
        (lambda: p.LinksSetting(schedule="random"), "not one of"),
        (lambda: p.LinksSetting(burst={"p_good_bad": 0.1}), "missing field"),
        (lambda: p.FlightSetting(action="takeoff"), "altitude"),
        (lambda: p.FlightSetting(action="land", ids=[1, 1]), "duplicate"),
        (lambda: p.FlightSetting(action="flip"), "not one of"),
        (lambda: p.IntruderTrack(name="a/b", pos_ned_m=[0, 0, 0], vel_ned_mps=[0, 0, 0], stamp_s=0.0), "invalid"),
        (lambda: p.GainsSetting(k1=0.4, k2=0.5, sigma_s=0.1, sender="gs*"), "invalid"),
        (lambda: p.UavStats(id=1, stamp_s=0.0, period_s=0.1, links=[p.LinkStat(peer_id=2)] * 2), "one entry"),
    ],
)
def test_invalid_settings_cannot_be_built(build, why):
    with pytest.raises(p.PayloadError, match=why):
        build()


def test_payload_error_is_an_agent_value_error():
    assert issubclass(p.PayloadError, AgentError) and issubclass(p.PayloadError, ValueError)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=20,
)


@st.composite
def mutated_payloads(draw):
    """A valid payload's JSON with one field replaced, deleted or added."""
    obj = draw(payloads)
    msg = json.loads(p.encode(obj))
    field = draw(st.sampled_from(sorted(msg)))
    action = draw(st.sampled_from(["replace", "delete", "add"]))
    if action == "replace":
        msg[field] = draw(json_values)
    elif action == "delete":
        del msg[field]
    else:
        msg[draw(st.text(max_size=8))] = draw(json_values)
    return p.key_for(S, obj), json.dumps(msg).encode()


@settings(max_examples=250, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(case=mutated_payloads())
def test_fuzzed_payloads_decode_or_raise_payload_error(case):
    key, data = case
    try:
        obj = p.decode(key, data)
    except p.PayloadError:
        return
    # whatever got through is a valid, re-encodable payload of the key's type
    assert p.key_for(S, obj) == key
    assert p.decode(key, p.encode(obj)) == obj


@settings(max_examples=300, deadline=None, derandomize=True)
@given(data=st.binary(max_size=200), kind=st.sampled_from(keys.SETTING_KINDS))
def test_random_bytes_never_crash_decode(data, kind):
    for key in (STATE_KEY, keys.cmd_key(S, kind), keys.intruder_key(S, "x")):
        with pytest.raises(p.PayloadError):
            p.decode(key, data)


def _checked_by_each_validator(cls, values: dict):
    """What construction gave before the per-class checker: every field's validator in turn."""
    out = dict(values)
    for name, validate, path in p._schema(cls):
        out[name] = validate(out[name], path)
    return out


HOSTILE_VALUES = [
    None, True, False, 0, 1, -1, 255, 2**63, -(2**63) - 1, 1.5, -1.5, -0.0, 1e9, -1e9, 1e300,
    math.nan, math.inf, -math.inf, np.float64(2.5), np.int64(3), np.bool_(True), np.nan,
    "", "x" * 300, "formation", "origin", "GUIDED", [], (), [1.0, 2.0, 3.0], [1, 2, 3], (1.0, 2.0, 3.0),
    (1.0, 2.0), [1.0, 2.0, 3.0, 4.0], (1.0, math.nan, 3.0), [1.0, math.inf, 3.0], ["a", 1.0, 2.0],
    np.array([1.0, 2.0, 3.0]), np.array(1.0), {}, {"origin": 1}, {"origin": -1}, {"origin": 1.0},
    {"bogus": 1}, {"origin": True}, {"lat_deg": 1.0, "lon_deg": 2.0, "alt_amsl_m": 3.0},
    {"lat_deg": 100.0, "lon_deg": 2.0, "alt_amsl_m": 3.0}, p.GeoPoint(lat_deg=1.0, lon_deg=2.0, alt_amsl_m=3.0),
    [6, 8], [0], [255], [True], [7, 7], (7,), [[1.0, 2.0], [3.0, 4.0]], [[1.0, 2.0], [3.0, 4.0, 5.0]],
    [[1, 2]], [(1, 2)], [[1.0, math.nan]],
]


def _nested(obj) -> list:
    """The payloads held in ``obj``'s fields (a state's GeoPoints, a stats' LinkStats, ...)."""
    out = []
    for value in vars(obj).values():
        for item in value if isinstance(value, tuple) else (value,):
            if isinstance(item, p._Checked):
                out.append(item)
    return out


def _assert_checks_agree(one) -> None:
    """Construction's checks, compiled per class with a cheap test of the common case first
    (payloads._checker), give the same fields and the same errors as every field's own
    validator, for ``one`` with each of its fields in turn replaced by each of HOSTILE_VALUES."""
    cls = type(one)
    check = p._CHECKERS[cls]  # compiled when ``one`` was built
    for name in vars(one):
        for value in HOSTILE_VALUES:
            values = {**vars(one), name: value}
            try:
                want = _checked_by_each_validator(cls, values)
            except p.PayloadError as exc:
                want = str(exc)
            probe = object.__new__(cls)
            vars(probe).update(values)
            try:
                check(probe)
                got = dict(vars(probe))
            except p.PayloadError as exc:
                got = str(exc)
            assert got == want, (cls.__name__, name, value)
            if isinstance(got, dict):
                assert {k: type(v) for k, v in got.items()} == {k: type(v) for k, v in want.items()}, (name, value)


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(obj=payloads)
def test_the_compiled_field_checks_agree_with_each_fields_validator(obj):
    for one in (obj, *_nested(obj)):
        _assert_checks_agree(one)


def test_the_compiled_field_checks_agree_for_every_payload_class():
    item = p.MissionItemPayload(frame=3, command=16, param1=0.0, param2=2.0, param3=0.0, param4=0.0,
                                x=473977420, y=85455940, z=10.0)
    home = (47.39, 8.54, 488.0)
    fixed = [
        p.UavState(id=3, seq=1, stamp_s=2.0, pos_ned_m=(1.0, 2.0, -3.0), vel_ned_mps=(0.0, 0.0, 0.0),
                   global_position=p.GeoPoint(lat_deg=47.0, lon_deg=8.0, alt_amsl_m=500.0), neighbours=(2, 4),
                   revisions={"origin": 5}, cmd_vel_ned_mps=(0.1, 0.0, 0.0), slot=7),
        p.UavStats(id=3, stamp_s=2.0, period_s=0.1, links=(p.LinkStat(peer_id=2, used=4),)),
        p.LinksSetting(burst=p.BurstSetting(p_good_bad=0.1, p_bad_good=0.5, loss_good=0.0, loss_bad=1.0)),
        p.MissionRequest(id=2, op="upload", items=(item, item), home=home),
        p.MissionReply(id=2, op="download", ok=True, count=1, items=(item,), home=home),
    ]
    fixed += [
        p.OriginSetting(lat_deg=47.0, lon_deg=8.0, alt_m=488.0),
        p.FormationSetting(offsets_ned_m=[(0.0, 0.0, 0.0), (-5.0, 5.0, 0.0)], shape="v"),
        p.TopologySetting(n=2, edges=[(1, 2)]),
        p.GainsSetting(k1=0.4, k2=1.0, sigma_s=0.1),
        p.AvoidanceSetting(c_m=8.0, c0_m=1.5, accel_mps2=3.0, phi_a=0.6, phi_p=0.3, phi_n=0.1, hysteresis_m=1.0,
                           sense_radius_m=20.0, body_radius_m=0.5),
        p.RouteSetting(waypoints_ned_m=[(0.0, 0.0, -10.0), (50.0, 0.0, -10.0)], speed_mps=2.0),
        p.FlightSetting(action="hold", ids=[1, 2]),
        p.IntruderTrack(name="hawk", pos_ned_m=(50.0, 0.0, -10.0), vel_ned_mps=(-5.0, 0.0, 0.0),
                        radius_m=1.0, stamp_s=1.0),
    ]
    covered = set()
    for obj in fixed:
        for one in (obj, *_nested(obj)):
            _assert_checks_agree(one)
            covered.add(type(one))
    assert covered == {c for c in _subclasses(p._Checked) if c is not p._Setting}


def _subclasses(cls) -> set:
    return {c for sub in cls.__subclasses__() for c in (sub, *_subclasses(sub))}


def test_payloads_are_utf8_json():
    data = p.encode(p.UavState(id=4, seq=0, stamp_s=1.0, vel_ned_mps=(0.0, 0.0, 0.0), flight_mode="GUIDÉ"))
    assert p.decode(STATE_KEY, data).flight_mode == "GUIDÉ"
    for other in (data.decode().encode("utf-16"), data.decode().encode("utf-32"), b"\xff" + data):
        with pytest.raises(p.PayloadError, match="not valid JSON"):
            p.decode(STATE_KEY, other)
