"""Who may talk on the swarm bus: a real router opened from `keys init`'s config, real clients.

Every forged publication is followed by a legitimate one from the same session: one session's
messages reach the router over one link in order, so once the legitimate one has arrived the
forged one had its chance, and its absence is a refusal, not a slow delivery.
"""

from __future__ import annotations

import pytest
import zenoh

from groundstation.keys import GROUNDSTATION_USER, agent_user
from tests.security.bus_clients import Inbox, open_client, payload
from tests.security.conftest import SWARM, RouterProcess, make_secure_swarm

pytestmark = pytest.mark.timeout(120)

S = f"swarm/{SWARM}"


def _config(layout, user: str) -> zenoh.Config:
    return zenoh.Config.from_file(str(layout.client_config(user)))


def _break_nothing(conf, layout):
    pass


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


def _certificate_not_from_the_swarm_ca(conf, layout):
    # A certificate with the right common name, but signed by another CA.
    other = make_secure_swarm(layout.root.parent / "other-ca")
    conf.insert_json5("transport/link/tls/connect_certificate", f'"{other.client_cert(agent_user(1))}"')
    conf.insert_json5("transport/link/tls/connect_private_key", f'"{other.client_key(agent_user(1))}"')


@pytest.mark.parametrize("tamper", [
    _no_credentials, _wrong_password, _unknown_user, _other_users_password, _plain_tcp,
    _no_swarm_ca, _no_client_certificate, _certificate_not_from_the_swarm_ca,
])
def test_the_router_refuses_a_client_without_valid_credentials(layout, router, tamper):
    conf = _config(layout, agent_user(1))
    tamper(conf, layout)
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        open_client(conf).close()


def test_the_untampered_agent_config_connects(layout, router):
    # The control for the refusals above: the same config without tampering gets in.
    conf = _config(layout, agent_user(1))
    _break_nothing(conf, layout)
    with open_client(conf) as session:
        assert list(session.info.routers_zid())


@pytest.fixture
def sessions(layout, router):
    opened = {user: open_client(layout.client_config(user))
              for user in (GROUNDSTATION_USER, *(agent_user(i) for i in (1, 2, 3)))}
    yield opened
    for session in opened.values():
        session.close()


def test_an_agent_may_publish_only_its_own_state_and_stats(sessions):
    gs_inbox, neighbour_inbox = Inbox(), Inbox()
    sessions[GROUNDSTATION_USER].declare_subscriber(f"{S}/**", gs_inbox)
    sessions["uav-3"].declare_subscriber(f"{S}/uav/*/state", neighbour_inbox)
    rogue = sessions["uav-1"]
    own_state = f"{S}/uav/1/state"
    neighbour_inbox.send_until_received(
        lambda: rogue.put(own_state, payload("state", "1", seq=0)), own_state)

    rogue.put(f"{S}/uav/2/state", payload("state", "2", north_m=500.0))
    rogue.put(f"{S}/uav/2/stats", payload("stats", "2"))
    rogue.put(f"{S}/uav/3/state", payload("state", "3", north_m=-500.0))
    rogue.put(f"{S}/uav/1/stats", payload("stats", "1", seq=1))
    rogue.put(own_state, payload("state", "1", seq=2))

    assert gs_inbox.wait_for(lambda i: len(i.bodies(own_state)) and b'"seq": 2' in i.bodies(own_state)[-1])
    assert neighbour_inbox.wait_for(lambda i: b'"seq": 2' in i.bodies(own_state)[-1])
    assert gs_inbox.bodies(f"{S}/uav/1/stats") == [payload("stats", "1", seq=1)]
    for forged in ("uav/2/state", "uav/2/stats", "uav/3/state"):
        assert f"{S}/{forged}" not in gs_inbox.keys() | neighbour_inbox.keys()


def test_only_the_ground_station_may_publish_settings_and_intruders(sessions):
    inboxes = {user: Inbox() for user in ("uav-2", "uav-3")}
    for user, inbox in inboxes.items():
        for key in (f"{S}/cmd/**", f"{S}/intruder/**", f"{S}/uav/*/state"):
            sessions[user].declare_subscriber(key, inbox)
    gs, rogue = sessions[GROUNDSTATION_USER], sessions["uav-1"]
    formation, intruder, rogue_state = f"{S}/cmd/formation", f"{S}/intruder/bird", f"{S}/uav/1/state"
    for inbox in inboxes.values():
        inbox.send_until_received(lambda: rogue.put(rogue_state, payload("state", "1")), rogue_state)
        inbox.send_until_received(lambda: gs.put(formation, payload("setting", "gs", revision=1)),
                                  formation)

    rogue.put(formation, payload("setting", "gs", kind="formation", revision=2**62, shape="forged"))
    rogue.put(intruder, payload("intruder", "gs", north_m=0.0, east_m=0.0))
    rogue.put(f"{S}/cmd/flight", payload("setting", "gs", kind="flight", command="land", note="forged"))
    rogue.put(rogue_state, payload("state", "1", seq="after-forgery"))
    gs.put(intruder, payload("intruder", "gs", north_m=100.0))
    for inbox in inboxes.values():
        assert inbox.wait_for(lambda i: b"after-forgery" in i.bodies(rogue_state)[-1])
        assert inbox.wait_key(intruder)
    # Clearing a track: the rogue's delete is refused, the ground station's arrives.
    rogue.delete(intruder)
    rogue.put(rogue_state, payload("state", "1", seq="after-delete"))
    for inbox in inboxes.values():
        assert inbox.wait_for(lambda i: b"after-delete" in i.bodies(rogue_state)[-1])
    gs.delete(intruder)

    for inbox in inboxes.values():
        assert inbox.wait_for(lambda i: len(i.samples_of(intruder)) >= 2)
        assert inbox.samples_of(intruder) == [(payload("intruder", "gs", north_m=100.0), "SampleKind.PUT"),
                                              (b"", "SampleKind.DELETE")]
        assert not any(b"forged" in body for body in inbox.bodies(formation))
        assert f"{S}/cmd/flight" not in inbox.keys()


def test_an_agent_cannot_claim_another_agents_presence(sessions):
    inbox = Inbox()
    gs, rogue = sessions[GROUNDSTATION_USER], sessions["uav-1"]
    gs.liveliness().declare_subscriber(f"{S}/uav/*", inbox)
    forged = rogue.liveliness().declare_token(f"{S}/uav/2")
    own = rogue.liveliness().declare_token(f"{S}/uav/1")
    try:
        assert inbox.wait_key(f"{S}/uav/1")
        alive = {str(reply.ok.key_expr) for reply in gs.liveliness().get(f"{S}/uav/*", timeout=5)
                 if reply.ok is not None}
        assert alive == {f"{S}/uav/1"}
        assert f"{S}/uav/2" not in inbox.keys()
    finally:
        forged.undeclare()
        own.undeclare()


def _settings_replies(asker: zenoh.Session) -> list[bytes]:
    # No consolidation: the default keeps one reply per key, which would hide a forged one.
    replies = asker.get(f"{S}/cmd/**", timeout=5, consolidation=zenoh.ConsolidationMode.NONE)
    return [reply.ok.payload.to_bytes() for reply in replies if reply.ok is not None]


def _answer_late_joiners(rogue: zenoh.Session, gs: zenoh.Session):
    forged = payload("setting", "gs", kind="formation", revision=2**62, shape="forged")
    honest = payload("setting", "gs", kind="formation", revision=1, shape="v")
    queryables = [rogue.declare_queryable(f"{S}/cmd/**",
                                          lambda q: q.reply(f"{S}/cmd/formation", forged)),
                  gs.declare_queryable(f"{S}/cmd/**", lambda q: q.reply(f"{S}/cmd/formation", honest))]
    return forged, honest, queryables


def _replies_once_both_could_answer(asker, honest, forged, want_forged: bool) -> list[bytes]:
    # Declarations take a moment to spread: ask until the expected answers are all there.
    for _ in range(50):
        replies = _settings_replies(asker)
        if honest in replies and (forged in replies or not want_forged):
            return replies
    raise AssertionError("the ground station's settings reply never arrived")


def test_a_late_joiner_gets_settings_only_from_the_ground_station(sessions):
    gs, rogue, joiner = sessions[GROUNDSTATION_USER], sessions["uav-1"], sessions["uav-3"]
    forged, honest, queryables = _answer_late_joiners(rogue, gs)
    try:
        replies = _replies_once_both_could_answer(joiner, honest, forged, want_forged=False)
        # Ask again after the rogue's declaration has had every chance to spread.
        replies += _settings_replies(joiner)
        assert forged not in replies
    finally:
        for q in queryables:
            q.undeclare()


def test_with_agents_answering_settings_a_stolen_agent_credential_can_forge_them(tmp_path):
    # The trade-off of `--agents-answer-settings`, shown, and the control that the test above
    # would see a forged reply if the router let it through.
    layout = make_secure_swarm(tmp_path / "swarm", agents_answer_settings=True)
    router = RouterProcess(layout.router_config)
    try:
        with open_client(layout.groundstation_config) as gs, \
                open_client(layout.agent_config(1)) as rogue, \
                open_client(layout.agent_config(3)) as joiner:
            forged, honest, queryables = _answer_late_joiners(rogue, gs)
            replies = _replies_once_both_could_answer(joiner, honest, forged, want_forged=True)
            assert forged in replies
            for q in queryables:
                q.undeclare()
    finally:
        router.stop()


def test_a_password_bound_to_another_agents_certificate_grants_nothing(layout, sessions):
    # mTLS: the ACL subject is user name AND certificate common name, so uav-1's stolen
    # password used with uav-2's certificate (or the reverse) may publish nothing.
    conf = _config(layout, agent_user(1))
    conf.insert_json5("transport/link/tls/connect_certificate", f'"{layout.client_cert("uav-2")}"')
    conf.insert_json5("transport/link/tls/connect_private_key", f'"{layout.client_key("uav-2")}"')
    inbox = Inbox()
    sessions[GROUNDSTATION_USER].declare_subscriber(f"{S}/uav/**", inbox)
    honest = sessions["uav-1"]
    with open_client(conf) as mixed:
        # Interleave: each honest arrival comes after a mixed-identity put that was sent first.
        for n in range(20):
            for uav in ("1", "2"):
                mixed.put(f"{S}/uav/{uav}/state", payload("state", uav, seq=f"mixed-{n}"))
            honest.put(f"{S}/uav/1/state", payload("state", "1", seq=f"honest-{n}"))
            assert inbox.wait_for(lambda i: any(f"honest-{n}".encode() in b
                                                for b in i.bodies(f"{S}/uav/1/state")))
    assert not any(b"mixed" in body for _, body, _ in inbox.samples)
