"""SwarmBus over real Zenoh sessions through a real router: round trips, receive times,
bad payloads counted and dropped, asyncio handover, failing callbacks contained."""

from __future__ import annotations

import asyncio
import dataclasses
import queue
import threading
import time

import pytest
import zenoh

from agent.bus import keys
from agent.bus import payloads as p
from agent.bus import session
from agent.bus.session import BusError, SwarmBus

S = "unit"
TIMEOUT_S = 30.0


def _state(uav_id: int, seq: int) -> p.UavState:
    return p.UavState(
        id=uav_id, seq=seq, stamp_s=time.time(), pos_ned_m=[seq, 0, -10], vel_ned_mps=[1, 0, 0], mode="formation"
    )


def _publish_until(bus: SwarmBus, make, received: queue.Queue, timeout_s: float = TIMEOUT_S):
    """Publish ``make(i)`` until the first one arrives (a fresh subscription takes a moment
    to reach the publisher), then return what arrived."""
    deadline = time.monotonic() + timeout_s
    i = 0
    while time.monotonic() < deadline:
        bus.publish(make(i))
        try:
            return received.get(timeout=0.05)
        except queue.Empty:
            i += 1
    raise AssertionError("nothing arrived")


def test_states_and_stats_round_trip_with_receive_time(router):
    with SwarmBus(router, S) as a, SwarmBus(router, S) as b:
        states: queue.Queue = queue.Queue()
        stats: queue.Queue = queue.Queue()
        b.on_states(lambda obj, recv_s: states.put((obj, recv_s)))
        b.on_stats(lambda obj, recv_s: stats.put((obj, recv_s)))
        first, recv_s = _publish_until(a, lambda i: _state(3, i), states)
        assert isinstance(first, p.UavState) and first.id == 3 and first.mode == "formation"
        assert first.stamp_s <= recv_s <= time.time()
        # one at a time, like an agent's control period (states may drop under congestion)
        for seq in range(1000, 1005):
            sent = _state(3, seq)
            a.publish(sent)
            while (obj := states.get(timeout=TIMEOUT_S)[0]).seq < 1000:
                pass  # warm-up samples still in flight
            assert obj == sent
        one = p.UavStats(id=3, stamp_s=time.time(), period_s=0.1, steps=10, links=[p.LinkStat(peer_id=4, used=9)])
        a.publish(one)
        obj, _ = stats.get(timeout=TIMEOUT_S)
        assert obj == one
        assert stats.empty() and b.counters.bad_payloads == 0


def test_bad_payloads_are_counted_and_dropped_good_ones_pass(router):
    with SwarmBus(router, S) as a, SwarmBus(router, S) as b:
        states: queue.Queue = queue.Queue()
        b.on_states(lambda obj, recv_s: states.put(obj))
        _publish_until(a, lambda i: _state(5, i), states)
        bad = [
            (keys.state_key(S, 5), b"not json"),
            (keys.state_key(S, 5), p.encode(_state(6, 1))),  # id 6 on UAV 5's key
            (keys.state_key(S, 5), p.encode(_state(5, 1)).replace(b'"v":1', b'"v":9')),
            (keys.state_key(S, 5), b" " * (p.MAX_PAYLOAD_BYTES + 10)),
        ]
        good = _state(5, 10_000)
        # all express and blocking (never dropped under congestion), so they arrive in order
        for key, data in bad + [(keys.state_key(S, 5), p.encode(good))]:
            a.session.put(key, data, express=True, congestion_control=zenoh.CongestionControl.BLOCK)
        while (obj := states.get(timeout=TIMEOUT_S)) != good:
            assert obj.seq < 10_000  # warm-up samples still in flight
        assert b.counters.bad_payloads == len(bad)
        assert "swarm/unit/uav/5/state" in b.counters.last_bad
        assert states.empty()


def test_other_swarms_are_not_heard(router):
    with SwarmBus(router, "red") as red, SwarmBus(router, "blue") as blue, SwarmBus(router, "blue") as blue2:
        heard_red: queue.Queue = queue.Queue()
        heard_blue: queue.Queue = queue.Queue()
        red.on_states(lambda obj, r: heard_red.put(obj))
        blue2.on_states(lambda obj, r: heard_blue.put(obj))
        _publish_until(blue, lambda i: _state(1, i), heard_blue)
        assert heard_red.empty()


def test_settings_and_intruders_with_clear(router):
    with SwarmBus(router, S) as gs, SwarmBus(router, S) as agent:
        settings: queue.Queue = queue.Queue()
        tracks: queue.Queue = queue.Queue()
        cleared: queue.Queue = queue.Queue()
        agent.on_settings(lambda obj, r: settings.put(obj))
        agent.on_intruders(lambda obj, r: tracks.put(obj), lambda name, r: cleared.put(name))
        gains = _publish_until(gs, lambda i: p.GainsSetting(k1=0.4, k2=0.5 + i * 1e-3, sigma_s=0.1), settings)
        assert isinstance(gains, p.GainsSetting)
        formation = p.FormationSetting(offsets_ned_m=[[0, 0], [-2, 2], [-2, -2]], shape="v", spacing_m=2.0)
        gs.publish(formation)
        while (obj := settings.get(timeout=TIMEOUT_S)) != formation:
            assert isinstance(obj, p.GainsSetting)  # warm-up samples still in flight
        track = p.IntruderTrack(name="hawk", pos_ned_m=[50, 0, -10], vel_ned_mps=[-5, 0, 0], radius_m=1.0, stamp_s=time.time())
        gs.publish(track)
        assert tracks.get(timeout=TIMEOUT_S) == track
        gs.clear_intruder("hawk")
        assert cleared.get(timeout=TIMEOUT_S) == "hawk"


def test_failing_callback_is_contained(router):
    with SwarmBus(router, S) as a, SwarmBus(router, S) as b:
        seen: queue.Queue = queue.Queue()

        def flaky(obj, recv_s):
            seen.put(obj.seq)
            if obj.seq % 2 == 0:
                raise RuntimeError("handler bug")

        b.on_states(flaky)
        got = [_publish_until(a, lambda i: _state(2, i), seen)]
        for seq in range(1000, 1006):  # paced like a control loop; the last one does not raise
            a.publish(_state(2, seq))
            while got[-1] != seq:
                got.append(seen.get(timeout=TIMEOUT_S))
        assert [s for s in got if s >= 1000] == list(range(1000, 1006))  # delivery went on after failures
        assert b.counters.callback_errors == sum(1 for seq in got if seq % 2 == 0)


def test_asyncio_handover_runs_callbacks_on_the_loop(router):
    async def main():
        loop = asyncio.get_running_loop()
        loop_thread = threading.get_ident()
        got: asyncio.Queue = asyncio.Queue()  # not thread-safe: only usable on the loop thread
        threads = set()

        def on_state(obj, recv_s):
            threads.add(threading.get_ident())
            got.put_nowait(obj)

        with SwarmBus(router, S) as sender, SwarmBus(router, S, loop=loop) as bus:
            bus.on_states(on_state)
            deadline = loop.time() + TIMEOUT_S
            seq = 0
            while True:
                sender.publish(_state(9, seq))
                try:
                    obj = await asyncio.wait_for(got.get(), 0.05)
                    break
                except TimeoutError:
                    seq += 1
                    assert loop.time() < deadline
            assert obj.id == 9
        assert threads == {loop_thread}

    asyncio.run(main())


def test_closed_bus_refuses_use_and_close_is_idempotent(router):
    bus = SwarmBus(router, S).open()
    assert bus.is_open and bus.routers()
    bus.close()
    bus.close()
    with pytest.raises(BusError, match="not open"):
        bus.publish(_state(1, 0))


def test_unreachable_router_is_a_clear_error():
    from tests.bus.conftest import free_endpoint

    with pytest.raises(BusError, match="cannot open"):
        SwarmBus(free_endpoint(), S).open()


def test_bad_swarm_name_is_refused_before_connecting(router):
    with pytest.raises(keys.BusKeyError):
        SwarmBus(router, "a/b")


def test_a_process_that_forgets_to_close_still_exits(router):
    """A callback subscriber and a queryable left open would hang the interpreter at exit;
    the bus closes leftover sessions first."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from agent.bus.session import SwarmBus\n"
        "from agent.bus.settings import SettingsStore\n"
        "bus = SwarmBus(sys.argv[1], 'unit').open()\n"
        "bus.on_states(lambda s, r: None)\n"
        "bus.serve_settings(SettingsStore())\n"
        "bus.declare_presence(1)\n"
        "print('leaving', flush=True)\n"
    )
    out = subprocess.run([sys.executable, "-c", code, router], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout == "leaving\n", out.stderr


def test_a_loop_that_falls_behind_gets_the_newest_sample_of_each_key_and_every_setting(router, monkeypatch):
    """While the loop is busy, samples wait bounded: a newer state, stats or intruder sample
    replaces the waiting one of its key (counted), settings all wait, in order, up to
    MAX_PENDING samples (more are dropped, counted)."""
    async def main():
        loop = asyncio.get_running_loop()
        states, settings, intruders = [], [], []
        with SwarmBus(router, S) as sender, SwarmBus(router, S, loop=loop) as bus:
            bus.on_states(lambda obj, r: states.append((obj.id, obj.seq)))
            bus.on_settings(lambda obj, r: settings.append(obj.k2))
            bus.on_intruders(lambda obj, r: intruders.append(("track", obj.pos_ned_m[0])),
                             lambda name, r: intruders.append(("clear", name)))
            track = p.IntruderTrack(name="hawk", pos_ned_m=[50, 0, -10], vel_ned_mps=[-5, 0, 0],
                                    radius_m=1.0, stamp_s=time.time())
            seq = 0
            deadline = loop.time() + TIMEOUT_S
            while not (states and settings and intruders):  # fresh subscriptions take a moment
                sender.publish(_state(3, seq))
                sender.publish(p.GainsSetting(k1=0.4, k2=0.1, sigma_s=0.1))
                sender.publish(track)
                seq += 1
                await asyncio.sleep(0.05)
                assert loop.time() < deadline

            def counted(send) -> None:
                """Send (again, if need be) until the bus has taken it off Zenoh."""
                before = bus.counters.received
                deadline = time.monotonic() + TIMEOUT_S
                while time.monotonic() < deadline:
                    send()
                    resend = time.monotonic() + 1.0
                    while time.monotonic() < resend:
                        if bus.counters.received > before:
                            return
                        time.sleep(0.001)  # the loop is meant to be blocked here
                raise AssertionError("the sample never reached the bus")

            # A last setting (reliable, and after the rest on the one link): once it is here, no
            # warm-up sample is still on its way.
            sender.publish(p.GainsSetting(k1=0.4, k2=0.2, sigma_s=0.1))
            while settings[-1] != 0.2:
                await asyncio.sleep(0.01)
                assert loop.time() < deadline
            states.clear(), settings.clear(), intruders.clear()
            # All of this while the loop is blocked (this is the loop's thread).
            for k in range(1, 51):
                for uav_id in (3, 4):
                    counted(lambda: sender.publish(_state(uav_id, 10_000 + k)))
            for k in range(5):
                counted(lambda: sender.publish(p.GainsSetting(k1=0.4, k2=0.5 + k / 10, sigma_s=0.1)))
            counted(lambda: sender.publish(track))
            sender.clear_intruder("hawk")  # a delete is not counted as received: the next put shows it came
            counted(lambda: sender.publish(dataclasses.replace(track, pos_ned_m=(40.0, 0.0, -10.0))))
            assert not states and not settings and not intruders
            await asyncio.sleep(0)  # the hand-over was queued before this task's next step
            assert sorted(states) == [(3, 10_050), (4, 10_050)]
            assert settings == [0.5, 0.6, 0.7, 0.8, 0.9]
            assert intruders == [("track", 40.0)]
            assert bus.counters.superseded >= 2 * 49 + 2
            assert bus.counters.overflowed == 0

            settings.clear()
            monkeypatch.setattr(session, "MAX_PENDING", 3)
            for k in range(5):  # blocked again
                counted(lambda: sender.publish(p.GainsSetting(k1=0.4, k2=1.0 + k / 10, sigma_s=0.1)))
            await asyncio.sleep(0)
            assert settings == [1.0, 1.1, 1.2]
            assert bus.counters.overflowed == 2

    asyncio.run(main())


def test_on_published_gives_every_valid_payload_with_its_key_and_own_bytes(router):
    with SwarmBus(router, S) as a, SwarmBus(router, S) as b:
        got: queue.Queue = queue.Queue()
        cleared: queue.Queue = queue.Queue()
        b.on_published(lambda key, obj, data, recv_s: got.put((key, obj, data)),
                       lambda key, recv_s: cleared.put(key))
        _publish_until(a, lambda i: _state(2, i), got)
        key = keys.state_key(S, 2)
        spaced = b'{ "v": 1, "type": "state", "sender": "2", "id": 2, "seq": 7,\n "stamp_s": 1.0, "vel_ned_mps": [0, 0, 0] }'
        sent = [
            (key, p.encode(_state(2, 10_000))),
            (key, b"not json"),  # refused: never handed over
            (key, spaced),  # valid though not as our encoder writes it: its bytes as they came
            (keys.stats_key(S, 2), p.encode(p.UavStats(id=2, stamp_s=1.0, period_s=0.1))),
            (keys.cmd_key(S, "gains"), p.encode(p.GainsSetting(k1=0.4, k2=0.5, sigma_s=0.1))),
            (keys.intruder_key(S, "hawk"), p.encode(p.IntruderTrack(
                name="hawk", pos_ned_m=[50, 0, -10], vel_ned_mps=[-5, 0, 0], radius_m=1.0, stamp_s=1.0))),
        ]
        for k, data in sent:
            a.session.put(k, data, express=True, congestion_control=zenoh.CongestionControl.BLOCK)
        # each key expression has its own subscriber, whose callbacks Zenoh may run on
        # another thread: in order per key, not across them
        rest, seen_first = [], False
        while not seen_first or len(rest) < 4:
            k, obj, data = got.get(timeout=TIMEOUT_S)
            if data == sent[0][1]:
                assert not seen_first
                seen_first = True
            elif isinstance(obj, p.UavState) and data != spaced:
                assert obj.seq < 10_000  # a warm-up state, batched, may come after an express put
            else:
                assert k != key or seen_first  # in order on its own key
                rest.append((k, obj, data))
        rest.sort(key=lambda r: r[0])
        assert [(k, data) for k, _obj, data in rest] == sorted([sent[2], *sent[3:]])
        assert [type(obj) for _k, obj, _data in rest] == [p.GainsSetting, p.IntruderTrack, p.UavState, p.UavStats]
        assert rest[2][1] == p.decode(key, spaced) and b.counters.bad_payloads == 1
        a.clear_intruder("hawk")
        assert cleared.get(timeout=TIMEOUT_S) == keys.intruder_key(S, "hawk")
        assert got.empty()
