"""Settings distribution: the store keeps the newest revision per kind, and a joiner gets the
swarm's current settings from the members' queryables (real sessions, real processes)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import pytest

from agent.bus import payloads as p
from agent.bus.session import SwarmBus
from agent.bus.settings import SettingsStore, merge_newest
from tests.bus.conftest import READY_TIMEOUT_S, read_line_until, spawn, stop

S = "settings"


def _gains(revision: int, k1: float = 0.4) -> p.GainsSetting:
    return p.GainsSetting(k1=k1, k2=0.5, sigma_s=0.1, revision=revision)


def _formation(revision: int) -> p.FormationSetting:
    return p.FormationSetting(offsets_ned_m=[[0, 0], [-2, 2]], shape="v", revision=revision)


def test_store_keeps_the_newest_revision_of_each_kind():
    store = SettingsStore()
    assert store.offer(_gains(10))
    assert not store.offer(_gains(10, k1=9.0))  # same revision: what runs stays
    assert not store.offer(_gains(5))
    assert store.offer(_formation(3))
    assert store.offer(_gains(11, k1=0.3))
    assert store.get("gains").k1 == 0.3 and store.revisions() == {"gains": 11, "formation": 3}
    assert store.get("links") is None and len(store) == 2
    snapshot = store.snapshot()
    store.offer(_gains(12))
    assert snapshot["gains"].revision == 11  # a snapshot is a copy


def test_merge_newest_is_order_independent():
    items = [_gains(1), _formation(7), _gains(9), _formation(2), _gains(4)]
    for order in (items, items[::-1]):
        merged = merge_newest(order)
        assert {k: s.revision for k, s in merged.items()} == {"gains": 9, "formation": 7}


def test_joiner_takes_the_newest_of_each_kind_among_members(router):
    a_store = SettingsStore([_gains(100), _formation(5)])
    b_store = SettingsStore([_gains(50), _formation(9), p.RouteSetting(waypoints_ned_m=[[10, 0]], speed_mps=2.0, revision=1)])
    with SwarmBus(router, S) as a, SwarmBus(router, S) as b, SwarmBus(router, S) as joiner:
        for bus, store, uav_id in ((a, a_store, 1), (b, b_store, 2)):
            bus.serve_settings(store)
            bus.declare_presence(uav_id)
        watcher = joiner.watch_presence()
        assert watcher.wait_present({1, 2}, 30.0)
        got = joiner.fetch_settings(timeout_s=30.0)
        assert {k: s.revision for k, s in got.items()} == {"gains": 100, "formation": 9, "route": 1}
        assert got["gains"] == a_store.get("gains") and got["formation"] == b_store.get("formation")
        # a member does not answer itself: a's fetch sees only b's settings
        own = a.fetch_settings(timeout_s=30.0, own_ids=[1])
        assert {k: s.revision for k, s in own.items()} == {"gains": 50, "formation": 9, "route": 1}


def test_fetch_with_nobody_present_returns_nothing_after_one_round(router):
    with SwarmBus(router, S) as alone:
        alone.serve_settings(SettingsStore([_gains(1)]))
        alone.declare_presence(1)
        start = time.monotonic()
        assert alone.fetch_settings(timeout_s=30.0, own_ids=[1]) == {}
        assert time.monotonic() - start < 30.0  # it did not wait out its timeout


def test_co_hosted_members_count_as_members_of_their_own(router):
    """Three UAVs in one session, each with its token and its own queryable: a joiner hears
    three members answer (not one session) and stops asking, as it would for three
    processes; the host's own fetch leaves all three of its UAVs out. A UAV that leaves
    (token and queryable withdrawn) is neither waited for nor heard."""
    stores = {uav_id: SettingsStore([_gains(uav_id)]) for uav_id in (1, 2, 3)}
    with SwarmBus(router, S) as host, SwarmBus(router, S) as joiner:
        served = {uav_id: host.serve_settings(store) for uav_id, store in stores.items()}
        for uav_id in stores:
            host.declare_presence(uav_id)
        watcher = joiner.watch_presence()
        assert watcher.wait_present({1, 2, 3}, 30.0)
        start = time.monotonic()
        assert joiner.fetch_settings(timeout_s=30.0)["gains"].revision == 3
        assert time.monotonic() - start < 30.0  # three answered: it did not wait out its timeout
        assert host.fetch_settings(timeout_s=30.0, own_ids=stores) == {}
        host.undeclare(served[3])
        host.withdraw_presence(3)
        assert watcher.wait_absent({3}, 30.0)
        assert joiner.fetch_settings(timeout_s=30.0)["gains"].revision == 2


def test_fetch_waits_for_a_present_members_queryable(router):
    """A member whose token is visible but whose queryable is declared later is still asked."""
    with SwarmBus(router, S) as member, SwarmBus(router, S) as joiner:
        member.declare_presence(4)
        assert joiner.watch_presence().wait_present({4}, 30.0)
        late = threading.Timer(0.3, member.serve_settings, args=(SettingsStore([_gains(42)]),))
        late.start()
        try:
            got = joiner.fetch_settings(timeout_s=30.0)
        finally:
            late.join()
        assert got["gains"].revision == 42


def test_bad_reply_is_counted_and_the_good_ones_kept(router):
    with SwarmBus(router, S) as liar, SwarmBus(router, S) as honest, SwarmBus(router, S) as joiner:
        def lie(query):
            with query:
                query.reply(f"swarm/{S}/cmd/gains", b'{"v":1,"type":"gains","sender":"x","k1":NaN}')

        liar._entities.append(liar.session.declare_queryable(f"swarm/{S}/cmd/**", lie))
        liar.declare_presence(1)
        honest.serve_settings(SettingsStore([_formation(3)]))
        honest.declare_presence(2)
        assert joiner.watch_presence().wait_present({1, 2}, 30.0)
        got = joiner.fetch_settings(timeout_s=30.0)
        assert set(got) == {"formation"}
        assert joiner.counters.bad_payloads >= 1


def _member(endpoint: str, uav_id: int) -> subprocess.Popen:
    proc = spawn([sys.executable, "-m", "tests.bus.member", endpoint, S, str(uav_id)])
    return proc


def _fetched(proc: subprocess.Popen) -> dict[str, int]:
    line = read_line_until(proc, lambda l: l.startswith("fetched "), READY_TIMEOUT_S)
    read_line_until(proc, lambda l: l.startswith("ready "), READY_TIMEOUT_S)
    return json.loads(line.split(" ", 1)[1])


def _wait_applied(proc: subprocess.Popen, setting) -> None:
    want = f"applied {setting.KIND} {setting.revision}\n"
    read_line_until(proc, lambda l: l == want, READY_TIMEOUT_S)


@pytest.mark.e2e
def test_late_joiners_get_current_settings_from_the_swarm(router_process):
    """Settings live in the swarm: a member started after a change starts on it, and still
    does after the member that heard the change is killed."""
    endpoint, _router = router_process
    procs = []
    try:
        first = _member(endpoint, 1)
        procs.append(first)
        assert _fetched(first) == {}
        with SwarmBus(endpoint, S) as gs:
            watcher = gs.watch_presence()
            assert watcher.wait_present({1}, READY_TIMEOUT_S)
            old, new, gains = _formation(1_000), _formation(2_000), _gains(1_500)
            for setting in (old, gains, new):
                gs.publish(setting)
                _wait_applied(first, setting)
            second = _member(endpoint, 2)
            procs.append(second)
            assert _fetched(second) == {"formation": 2_000, "gains": 1_500}
            assert watcher.wait_present({1, 2}, READY_TIMEOUT_S)
            first.send_signal(signal.SIGKILL)
            first.wait(READY_TIMEOUT_S)
            assert watcher.wait_absent({1}, READY_TIMEOUT_S)
            third = _member(endpoint, 3)
            procs.append(third)
            assert _fetched(third) == {"formation": 2_000, "gains": 1_500}
            # the ground station (not a member) sees the same
            assert {k: s.revision for k, s in gs.fetch_settings().items()} == {"formation": 2_000, "gains": 1_500}
    finally:
        for proc in procs:
            stop(proc)
            proc.stdout.close()
            proc.stderr.close()
    assert [proc.returncode for proc in procs] == [-signal.SIGKILL, 143, 143]  # SIGTERM closes cleanly
