"""Who may talk on the swarm bus: `groundstation router --config` opened from `keys init`'s
router config in its own process, and real `SwarmBus` clients with the generated configs.

Forgeries go out as plain session puts, as an attacker would send them, and each is followed by
a legitimate put from the same session: one session's messages reach the router over one link
in order, so once the legitimate one has arrived the forged one had its chance, and its absence
is a refusal, not a slow delivery.
"""

from __future__ import annotations

import threading
import time

import pytest
import zenoh

from agent.bus.keys import mission_key
from agent.bus.payloads import FlightSetting, MissionReply, MissionRequest, decode, encode
from agent.bus.session import BusError, SwarmBus
from agent.bus.settings import SettingsStore
from groundstation.keys import agent_user
from tests.security.bus_clients import Collector, Witness, forge, formation, intruder, state, stats
from tests.security.conftest import SWARM, RouterProcess, make_secure_swarm

pytestmark = pytest.mark.timeout(120)

FORGED_REVISION = 2**62  # newer than anything: an agent would apply it at once


def _config(layout, user: str) -> zenoh.Config:
    return zenoh.Config.from_file(str(layout.client_config(user)))


def _no_credentials(conf, layout):
    conf.insert_json5("transport/auth/usrpwd", "{}")


def _wrong_password(conf, layout):
    conf.insert_json5("transport/auth/usrpwd/password", '"not-the-password"')


def _unknown_user(conf, layout):
    conf.insert_json5("transport/auth/usrpwd/user", '"uav-99"')


def _other_users_password(conf, layout):
    theirs = _config(layout, agent_user(2)).get_json("transport/auth/usrpwd/password")
    conf.insert_json5("transport/auth/usrpwd/password", theirs)


def _plain_tcp(conf, layout):
    endpoint = conf.get_json("connect/endpoints")
    conf.insert_json5("connect/endpoints", endpoint.replace('"tls/', '"tcp/'))


def _no_swarm_ca(conf, layout):
    conf.insert_json5("transport/link/tls/root_ca_certificate", "null")


def _no_client_certificate(conf, layout):
    conf.insert_json5("transport/link/tls/connect_certificate", "null")
    conf.insert_json5("transport/link/tls/connect_private_key", "null")


def _certificate_from_another_ca(conf, layout):
    # The right common name, signed by another swarm's CA.
    other = make_secure_swarm(layout.root.parent / "other-ca")
    conf.insert_json5("transport/link/tls/connect_certificate", f'"{other.client_cert(agent_user(1))}"')
    conf.insert_json5("transport/link/tls/connect_private_key", f'"{other.client_key(agent_user(1))}"')


@pytest.mark.parametrize("tamper", [
    _no_credentials, _wrong_password, _unknown_user, _other_users_password, _plain_tcp,
    _no_swarm_ca, _no_client_certificate, _certificate_from_another_ca,
])
def test_the_router_refuses_a_client_without_valid_credentials(layout, router, tamper):
    conf = _config(layout, agent_user(1))
    tamper(conf, layout)
    with pytest.raises(BusError, match="Unable to connect"):
        SwarmBus(conf, swarm=SWARM).open().close()


def test_the_untampered_agent_config_connects(layout, router):
    # The control for the refusals above: the same config, untouched, gets in.
    with SwarmBus(_config(layout, agent_user(1)), swarm=SWARM) as bus:
        assert bus.routers()


def _ids(items) -> set[int]:
    return {item.id for item in items}


def test_declared_publishers_keep_delivering_to_a_recorder_of_the_whole_swarm(buses):
    # Under default deny a declared publisher stops after its first put unless the router
    # passes it the subscribers' declarations; a recorder subscribes to all of swarm/<s>/**.
    gs, agent = buses["groundstation"], buses["uav-2"]
    recorder = Witness(gs)
    published = [state(2, seq=n) for n in range(5)] + [stats(2, steps=n) for n in range(5)]
    # One at a time, each re-sent until seen: states and stats are sent best-effort (congestion
    # DROP), so on a loaded machine a burst may lose one; a publisher that stopped delivering
    # after its first put would never get the next one through.
    for obj in published:
        recorder.repeat_until(lambda: agent.publish(obj), lambda got: recorder.saw(obj, SWARM))
    gs.publish(setting := formation("v", revision=5))
    assert recorder.wait_saw(setting, SWARM)


def test_an_agent_may_publish_only_its_own_state_and_stats(buses):
    gs, neighbour, rogue = buses["groundstation"], buses["uav-3"], buses["uav-1"]
    witness, gs_stats, neighbour_states = Witness(gs), Collector(), Collector()
    gs.on_stats(gs_stats)
    neighbour.on_states(neighbour_states)
    neighbour_states.repeat_until(lambda: rogue.publish(state(1, seq=0)), lambda got: _ids(got) == {1})
    gs_stats.repeat_until(lambda: rogue.publish(stats(1, steps=0)), lambda got: _ids(got) == {1})

    forged = [state(2, seq=0, north_m=500.0), stats(2), state(3, seq=0, north_m=-500.0)]
    own_stats, sentinel = stats(1, steps=7), state(1, seq=99)
    for obj in (*forged, own_stats, sentinel):
        forge(rogue, obj)

    assert witness.wait_saw(sentinel, SWARM)
    assert witness.saw(own_stats, SWARM)
    assert not any(witness.saw(obj, SWARM) for obj in forged)
    assert neighbour_states.wait_for(lambda got: sentinel in got)
    assert gs_stats.wait_for(lambda got: own_stats in got)
    assert _ids(neighbour_states.items) == _ids(gs_stats.items) == {1}
    assert gs.counters.bad_payloads == neighbour.counters.bad_payloads == 0


def test_an_agent_subscribed_by_neighbour_id_hears_those_neighbours_on_the_secure_bus(buses):
    # per-UAV state keys (on_states(ids=...)) fall within the agents' read rule
    gs, agent = buses["groundstation"], buses["uav-1"]
    near, everyone = Collector(), Collector()
    subscription = agent.on_states(near, ids={2})
    gs.on_states(everyone)
    near.repeat_until(lambda: buses["uav-2"].publish(state(2, seq=0)), lambda got: _ids(got) == {2})
    subscription.set_ids({3})
    near.repeat_until(lambda: buses["uav-3"].publish(state(3, seq=0)), lambda got: 3 in _ids(got))
    left, sentinel = state(2, seq=50), state(3, seq=50)
    buses["uav-2"].publish(left)
    buses["uav-3"].publish(sentinel)
    assert everyone.wait_for(lambda got: sentinel in got and left in got)
    assert near.wait_for(lambda got: sentinel in got)
    assert left not in near.items
    assert agent.counters.bad_payloads == 0


def test_only_the_ground_station_may_publish_settings_and_intruders(buses):
    gs, rogue = buses["groundstation"], buses["uav-1"]
    witness = Witness(gs)
    honest = {user: (Collector(), Collector(), Collector()) for user in ("uav-2", "uav-3")}
    for user, (settings, tracks, clears) in honest.items():
        buses[user].on_settings(settings)
        buses[user].on_intruders(tracks, on_clear=clears)
        settings.repeat_until(lambda: gs.publish(formation("v", revision=1)), lambda got: len(got) > 0)
    witness.repeat_until(lambda: rogue.publish(state(1, seq=0)), lambda got: len(got) > 0)

    forged = [formation("forged", revision=FORGED_REVISION),
              FlightSetting(action="land", revision=FORGED_REVISION), intruder("bird", north_m=0.0)]
    for obj in forged:
        forge(rogue, obj)
    forge(rogue, sentinel := state(1, seq=1))
    assert witness.wait_saw(sentinel, SWARM)
    assert not any(witness.saw(obj, SWARM) for obj in forged)

    # Clearing a track: the rogue's delete is refused, the ground station's arrives.
    gs.publish(track := intruder("bird", north_m=100.0))
    assert witness.wait_saw(track, SWARM)
    rogue.clear_intruder("bird")  # a plain session delete
    forge(rogue, sentinel := state(1, seq=2))
    assert witness.wait_saw(sentinel, SWARM)
    assert not [entry for entry in witness.items if entry[1] == "DELETE"]
    gs.clear_intruder("bird")

    for user, (settings, tracks, clears) in honest.items():
        assert clears.wait_for(lambda got: got == ["bird"])
        assert tracks.items == [track]
        assert {(s.KIND, s.shape) for s in settings.items} == {("formation", "v")}
        assert buses[user].counters.bad_payloads == 0


def test_an_agent_cannot_claim_another_agents_presence(buses):
    gs, rogue = buses["groundstation"], buses["uav-1"]
    watcher = gs.watch_presence()
    rogue.declare_presence(2)
    rogue.declare_presence(1)
    assert watcher.wait_present({1}, timeout_s=10)
    assert watcher.members() == frozenset({1})


def test_an_agent_holds_only_its_own_region_token_and_sees_the_others(buses):
    # region tokens (agent.bus.regions): agent 2 watches; the rogue 1 claims UAV 3's cells
    # before its own, so that its own arriving shows that the claim had its turn and failed
    watcher, rogue = buses["uav-2"], buses["uav-1"]
    seen, cond = [], threading.Condition()

    def on_change(uav_id, cell, appeared):
        with cond:
            seen.append((uav_id, cell, appeared))
            cond.notify_all()
    watcher.watch_regions(on_change)
    buses["uav-3"].place(3, (100.0, 0.0, -5.0))
    with cond:
        assert cond.wait_for(lambda: (3, (4, 0), True) in seen, 10)
    rogue.place(3, (0.0, 0.0, -5.0))  # the bus keys its tokens by id: this is the rogue claiming 3
    rogue.place(1, (0.0, 30.0, -5.0))
    with cond:
        assert cond.wait_for(lambda: (1, (0, 1), True) in seen, 10)
    assert (3, (0, 0), True) not in seen
    assert [s for s in seen if s[0] == 3] == [(3, (4, 0), True)]


def _serve_forged_and_honest(rogue: SwarmBus, gs: SwarmBus, rogue_id: int):
    forged, honest = formation("forged", FORGED_REVISION), formation("v", revision=1)
    rogue.serve_settings(SettingsStore([forged]))
    gs.serve_settings(SettingsStore([honest]))
    # Declarations of one session reach the router in order: once the rogue's presence token
    # is seen, its queryable has been declared there too.
    rogue.declare_presence(rogue_id)
    assert gs.watch_presence().wait_present({rogue_id}, timeout_s=10)
    return forged, honest


def _fetch_formation(joiner: SwarmBus, joiner_id: int, want) -> object:
    # Right after a declaration a query may reach nobody: fetch until a formation comes back.
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        got = joiner.fetch_settings(own_ids=[joiner_id], timeout_s=2).get("formation")
        if got == want:
            return got
    raise AssertionError(f"the late joiner never fetched {want}")


def test_a_late_joiner_takes_settings_only_from_the_ground_station(buses):
    gs, rogue, joiner = buses["groundstation"], buses["uav-1"], buses["uav-3"]
    forged, honest = _serve_forged_and_honest(rogue, gs, rogue_id=1)
    assert _fetch_formation(joiner, 3, want=honest) == honest
    assert joiner.fetch_settings(own_ids=[3], timeout_s=2)["formation"] == honest


def test_with_agents_answering_settings_a_stolen_agent_credential_can_forge_them(tmp_path):
    # The trade-off of `--agents-answer-settings`, shown; and the control that the test above
    # would see the forged setting if the router let the rogue's reply through.
    layout = make_secure_swarm(tmp_path / "swarm", agents_answer_settings=True)
    router = RouterProcess(layout.router_config)
    try:
        with SwarmBus(str(layout.groundstation_config), swarm=SWARM) as gs, \
                SwarmBus(str(layout.agent_config(1)), swarm=SWARM) as rogue, \
                SwarmBus(str(layout.agent_config(3)), swarm=SWARM) as joiner:
            forged, _ = _serve_forged_and_honest(rogue, gs, rogue_id=1)
            assert _fetch_formation(joiner, 3, want=forged) == forged
    finally:
        router.stop()


def test_a_password_with_another_agents_certificate_grants_nothing(layout, buses):
    # mTLS: an ACL subject is user name AND certificate common name, so uav-1's stolen
    # password with uav-2's certificate may publish neither uav-1's nor uav-2's state.
    conf = _config(layout, agent_user(1))
    conf.insert_json5("transport/link/tls/connect_certificate", f'"{layout.client_cert("uav-2")}"')
    conf.insert_json5("transport/link/tls/connect_private_key", f'"{layout.client_key("uav-2")}"')
    seen = Collector()
    buses["groundstation"].on_states(seen)
    honest = buses["uav-1"]
    with SwarmBus(conf, swarm=SWARM) as mixed:
        # Interleaved: each honest state is sent after two mixed-identity ones.
        for n in range(20):
            forge(mixed, state(1, seq=1000 + n))
            forge(mixed, state(2, seq=1000 + n))
            forge(honest, state(1, seq=n))
            assert seen.wait_for(lambda got: any(s.seq == n for s in got))
    assert all(s.id == 1 and s.seq < 1000 for s in seen.items)


def _answer_missions(bus: SwarmBus, uav_id: int, count: int, asked: list) -> None:
    """Answer every mission query on UAV ``uav_id``'s key with a download of ``count`` items."""
    key = mission_key(SWARM, uav_id)

    def on_query(query) -> None:
        asked.append(uav_id)
        reply = MissionReply(id=uav_id, op="download", ok=True, count=count)
        query.reply(key, encode(reply))
        query.drop()

    bus.serve_queries(key, on_query)


def _missions(bus: SwarmBus, uav_id: int, timeout_s: float = 10.0) -> list[int]:
    key = mission_key(SWARM, uav_id)
    replies = bus.session.get(key, payload=encode(MissionRequest(id=uav_id, op="download")),
                              target=zenoh.QueryTarget.ALL, timeout=timeout_s)
    return [decode(key, r.ok.payload, MissionReply).count for r in replies if r.ok is not None]


def test_each_agent_answers_mission_queries_on_its_own_key_only_and_only_the_ground_station_asks(buses):
    gs, agent, rogue, other = buses["groundstation"], buses["uav-1"], buses["uav-2"], buses["uav-3"]
    asked: list = []
    _answer_missions(agent, 1, count=4, asked=asked)
    _answer_missions(rogue, 1, count=99, asked=asked)  # a forged answer for UAV 1's vehicle
    _answer_missions(rogue, 2, count=7, asked=asked)
    # declarations of one session reach the router in order: once the tokens are seen, the
    # queryables have been declared there too
    agent.declare_presence(1)
    rogue.declare_presence(2)
    assert gs.watch_presence().wait_present({1, 2}, timeout_s=10)
    assert _missions(gs, 1) == [4]  # the rogue's queryable on UAV 1's key never heard it
    assert _missions(gs, 2) == [7]
    assert asked.count(1) == 1 and asked.count(2) == 1
    # another agent may not ask UAV 1's agent to touch its vehicle's mission
    assert _missions(other, 1, timeout_s=3.0) == []
    assert _missions(gs, 1) == [4]  # asked after the refused one, and answered
    assert asked.count(1) == 2
