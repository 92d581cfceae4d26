"""Zenoh configs: endpoints become clients of a router, files are used as written, scouting
stays off unless a file turns it on, bad specs get clear errors."""

from __future__ import annotations

import json

import pytest
import zenoh

from agent.bus import zconfig
from tests.bus.conftest import free_endpoint


def _get(conf: zenoh.Config, key: str):
    return json.loads(conf.get_json(key))


def test_endpoint_spec_is_a_client_of_that_router_without_scouting():
    conf = zconfig.client_config("tcp/127.0.0.1:17447")
    assert _get(conf, "mode") == "client"
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:17447"]
    assert _get(conf, "scouting/multicast/enabled") is False


def test_router_and_peer_configs():
    router = zconfig.router_config(["tcp/127.0.0.1:17448", "tcp/127.0.0.1:17449"])
    assert _get(router, "mode") == "router"
    assert zconfig.listen_endpoints(router) == ["tcp/127.0.0.1:17448", "tcp/127.0.0.1:17449"]
    assert _get(router, "scouting/multicast/enabled") is False
    peer = zconfig.peer_config(["tcp/127.0.0.1:17450"], ["tcp/127.0.0.1:17451"])
    assert _get(peer, "mode") == "peer"
    assert _get(peer, "connect/endpoints") == ["tcp/127.0.0.1:17451"]
    assert _get(peer, "scouting/multicast/enabled") is False


def test_file_spec_is_used_as_written_and_scouting_is_forced_off_only_if_unset(tmp_path):
    plain = tmp_path / "client.json5"
    plain.write_text('{ mode: "client", // a JSON5 comment\n connect: { endpoints: ["tcp/127.0.0.1:17452"] } }')
    conf = zconfig.client_config(str(plain))
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:17452"]
    assert _get(conf, "scouting/multicast/enabled") is False
    loopback = tmp_path / "lo.json5"
    loopback.write_text('{ mode: "peer", scouting: { multicast: { enabled: true, interface: "lo" } } }')
    conf = zconfig.client_config(str(loopback))
    assert _get(conf, "scouting/multicast/enabled") is True
    assert _get(conf, "scouting/multicast/interface") == "lo"


def test_router_file_must_be_a_router(tmp_path):
    f = tmp_path / "r.json5"
    f.write_text('{ mode: "client" }')
    with pytest.raises(zconfig.ZenohConfigError, match="router"):
        zconfig.router_file(str(f))
    f.write_text('{ mode: "router", listen: { endpoints: ["tcp/127.0.0.1:17453"] } }')
    assert zconfig.listen_endpoints(zconfig.router_file(str(f))) == ["tcp/127.0.0.1:17453"]


@pytest.mark.parametrize(
    ("spec", "why"),
    [
        ("", "empty"),
        ("   ", "empty"),
        ("/no/such/file.json5", "neither a Zenoh endpoint"),
        ("tcp/127.0.0.1", "HOST:PORT"),
        ("tcp/127.0.0.1:70000", "HOST:PORT"),
        ("tcp/:7447", "HOST:PORT"),
    ],
)
def test_bad_specs_say_what_is_wrong(spec, why):
    with pytest.raises(zconfig.ZenohConfigError, match=why):
        zconfig.client_config(spec)


def test_unparsable_file_names_the_file(tmp_path):
    f = tmp_path / "broken.json5"
    f.write_text("{ mode: ")
    with pytest.raises(zconfig.ZenohConfigError, match="broken.json5"):
        zconfig.client_config(str(f))


def test_bad_listen_endpoints_are_refused():
    with pytest.raises(zconfig.ZenohConfigError):
        zconfig.router_config([])
    with pytest.raises(zconfig.ZenohConfigError, match="not a Zenoh endpoint"):
        zconfig.router_config(["127.0.0.1:7447"])


def test_built_configs_open_and_connect(router):
    """A client built from an endpoint really reaches the router built by router_config."""
    with zenoh.open(zconfig.client_config(router)) as session:
        assert session.info.routers_zid()


def test_peer_configs_connect_to_each_other():
    a_ep, b_ep = free_endpoint(), free_endpoint()
    with zenoh.open(zconfig.peer_config([a_ep])) as a, zenoh.open(zconfig.peer_config([b_ep], [a_ep])) as b:
        assert str(a.zid()) in {str(z) for z in b.info.peers_zid()}


def test_arguments_helper_defaults():
    import argparse

    parser = argparse.ArgumentParser()
    zconfig.add_arguments(parser)
    args = parser.parse_args([])
    assert args.zenoh == zconfig.DEFAULT_ENDPOINT and args.swarm == "default"
    args = parser.parse_args(["--zenoh", "conf.json5", "--swarm", "red"])
    assert (args.zenoh, args.swarm) == ("conf.json5", "red")
