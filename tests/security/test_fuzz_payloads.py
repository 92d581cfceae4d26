"""Fuzzing the bus payload decoding that agents and the ground station run on every sample.

1. Property-based (hypothesis, derandomized, bounded): `decode` of mutated valid payloads,
   arbitrary JSON and arbitrary bytes either returns a valid payload that survives a round
   trip or raises PayloadError; nothing else escapes.
2. Through a real router: a seeded mutation fuzzer puts a few hundred hostile payloads on every
   topic a `SwarmBus` subscribes to; the bus counts every one as received or dropped, its
   callbacks see only valid objects, and it still delivers afterwards.
Each prints its figures (run with -s to see them).
"""

from __future__ import annotations

import collections
import json
import random
import sys
import time

import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.bus import keys
from agent.bus.payloads import (SETTING_TYPES, FlightSetting, GainsSetting, LinksSetting, PayloadError,
                                TopologySetting, decode, encode, key_for)
from agent.bus.session import SwarmBus
from tests.security.bus_clients import Collector, formation, intruder, state, stats
from tests.security.conftest import RouterProcess, free_port

pytestmark = pytest.mark.timeout(120)

SWARM = "fuzz"
SEEDS = [
    state(3, seq=5, north_m=12.5), stats(3, steps=40), formation("v", revision=10),
    intruder("bird", north_m=30.0), GainsSetting(k1=0.4, k2=0.39, sigma_s=0.2, revision=11),
    TopologySetting(n=3, edges=((1, 2), (2, 3)), revision=12),
    FlightSetting(action="takeoff", alt_m=10.0, ids=(1, 2), revision=13),
    LinksSetting(loss_p=0.5, seed=4, revision=14),
]
SEED_MESSAGES = [(key_for(SWARM, obj), json.loads(encode(obj))) for obj in SEEDS]
VALID_KEYS = [key for key, _ in SEED_MESSAGES] + [keys.cmd_key(SWARM, k) for k in SETTING_TYPES]

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(min_value=-2**70, max_value=2**70)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12)


def _nearby(value):
    """Values a field might plausibly hold: the same value, a nearby number, a shorter list."""
    if isinstance(value, bool) or value is None:
        return st.sampled_from([value, not value, None, 0])
    if isinstance(value, int | float):
        return st.sampled_from([value, -value, value + 1, value * 1e6, 0, float("nan"), 1e400])
    if isinstance(value, list):
        return st.sampled_from([value, value[:-1], value + value, [], [value]])
    if isinstance(value, dict):
        return st.sampled_from([value, {}, {"x": value}, dict(value, extra=1)])
    return st.sampled_from([value, "", value * 40, value.upper()])


def mutate_fields(draw, message: dict) -> dict:
    """``message`` with up to two fields changed, replaced, deleted or added."""
    message = dict(message)
    for _ in range(draw(st.integers(0, 2))):
        field = draw(st.sampled_from(sorted(message) + ["extra"]))
        action = draw(st.sampled_from(["nearby", "nearby", "replace", "delete"]))
        if action == "delete":
            message.pop(field, None)
        elif action == "nearby" and field in message:
            message[field] = draw(_nearby(message[field]))
        else:
            message[field] = draw(json_values)
    return message


@st.composite
def mutated_messages(draw) -> tuple[str, bytes]:
    key, message = draw(st.sampled_from(SEED_MESSAGES))
    message = mutate_fields(draw, message)
    if draw(st.integers(0, 9)) == 0:  # now and then, the right body on the wrong key
        key = draw(st.sampled_from([*VALID_KEYS, "swarm/fuzz/uav/0/state", "swarm/x/cmd/nope"]))
    return key, json.dumps(message).encode()  # allow_nan: NaN and Infinity tokens reach decode


inputs = st.one_of(
    mutated_messages(), mutated_messages(), mutated_messages(),
    st.tuples(st.sampled_from(VALID_KEYS), json_values.map(lambda v: json.dumps(v).encode())),
    st.tuples(st.sampled_from(VALID_KEYS), st.binary(max_size=200)))

OUTCOMES: collections.Counter = collections.Counter()


@settings(max_examples=800, derandomize=True, database=None, deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(inputs)
def test_decode_returns_a_valid_payload_or_raises_payload_error_only(case):
    key, data = case
    try:
        obj = decode(key, data)
    except PayloadError as exc:
        OUTCOMES["dropped: " + str(exc).split(":")[0][:40]] += 1
        return
    OUTCOMES["accepted"] += 1
    assert key_for(SWARM, obj) == key
    assert decode(key, encode(obj)) == obj


def test_zz_print_decode_fuzz_figures():
    # Runs after the property test in this module (pytest keeps file order).
    total = sum(OUTCOMES.values())
    assert total >= 800
    print(f"\ndecode fuzz: {total} inputs, {OUTCOMES['accepted']} accepted, "
          f"{total - OUTCOMES['accepted']} dropped with PayloadError, 0 other exceptions",
          file=sys.stderr)
    for outcome, count in OUTCOMES.most_common(8):
        print(f"  {count:5d}  {outcome}", file=sys.stderr)
    assert OUTCOMES["accepted"] > 0  # the fuzzer also reaches the valid side


def _mutate(rng: random.Random, data: bytes) -> bytes:
    """One of: flipped bytes, cut short, a field value replaced by something hostile."""
    choice = rng.randrange(4)
    if choice == 0:
        buf = bytearray(data)
        for _ in range(rng.randint(1, 4)):
            buf[rng.randrange(len(buf))] = rng.randrange(256)
        return bytes(buf)
    if choice == 1:
        return data[: rng.randrange(len(data))]
    message = json.loads(data)
    field = rng.choice(sorted(message))
    message[field] = rng.choice([None, float("nan"), float("inf"), -1, 2**80, "x" * 300, [[[]]],
                                 {"a": 1}, True, "", 1e308 * 10, [1.0] * 300])
    return json.dumps(message).encode()


def test_a_swarm_bus_counts_every_hostile_payload_and_keeps_delivering(tmp_path):
    rng = random.Random(20261213)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = RouterProcess.listening(endpoint)
    cases = [(key, _mutate(rng, encode(obj))) for _ in range(50) for obj in SEEDS
             for key in [key_for(SWARM, obj)]]
    cases.append((keys.state_key(SWARM, 3), b"[" * 200_000))  # deep nesting
    cases.append((keys.state_key(SWARM, 3), b" " * 300_000))  # over the size limit
    expected_valid = 0
    for key, data in cases:
        try:
            decode(key, data)
            expected_valid += 1
        except PayloadError:
            pass
    try:
        with SwarmBus(endpoint, swarm=SWARM) as target, \
                zenoh.open(zenoh.Config.from_json5(json.dumps(
                    {"mode": "client", "connect": {"endpoints": [endpoint]},
                     "scouting": {"multicast": {"enabled": False}}}))) as fuzzer:
            seen = Collector()
            target.on_states(seen)
            target.on_stats(seen)
            target.on_settings(seen)
            target.on_intruders(seen)
            # A session drops puts for which it has not yet heard of a subscriber: wait until
            # the fuzzer knows one for every key it will use, so every put is counted.
            publishers = {key: fuzzer.declare_publisher(key) for key, _ in cases}
            deadline = time.monotonic() + 15
            while not all(p.matching_status.matching for p in publishers.values()):
                assert time.monotonic() < deadline, "the target's subscriptions never reached the fuzzer"
                time.sleep(0.05)
            sentinel = state(1, seq=999)
            for key, data in [*cases, (key_for(SWARM, sentinel), encode(sentinel))]:
                fuzzer.put(key, data, congestion_control=zenoh.CongestionControl.BLOCK)
            # Each subscription's callbacks run in order, but not in order with the others'.
            while (target.counters.received + target.counters.bad_payloads < len(cases) + 1
                   and time.monotonic() < deadline + 30):
                time.sleep(0.05)
            received, dropped = target.counters.received, target.counters.bad_payloads
            print(f"\nbus fuzz: {len(cases)} hostile payloads through a real router: "
                  f"{received - 1} accepted (+1 sentinel), {dropped} dropped and counted, "
                  f"{target.counters.callback_errors} callback errors", file=sys.stderr)
            assert received + dropped == len(cases) + 1
            assert (received - 1, dropped) == (expected_valid, len(cases) - expected_valid)
            assert seen.wait_for(lambda got: sentinel in got and len(got) == received)
            assert target.counters.callback_errors == 0
    finally:
        router.stop()
