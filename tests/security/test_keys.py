"""`groundstation keys init`: what it writes, with which permissions, and that it really works."""

from __future__ import annotations

import ipaddress
import json
import stat
import subprocess
import sys

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from groundstation.keys import (GROUNDSTATION_USER, SIGNING_KEY_BYTES, CryptographyIssuer, Endpoint,
                                KeysError, OpensslIssuer, SecretsLayout, SwarmSecretsSpec,
                                agent_user, init_secrets)
from agent.bus.session import SwarmBus
from tests.security.bus_clients import Collector, state
from tests.security.conftest import SWARM, RouterProcess, free_port

pytestmark = pytest.mark.timeout(120)

USERS = [GROUNDSTATION_USER, *(agent_user(i) for i in (1, 2, 3))]


def _spec(**fields) -> SwarmSecretsSpec:
    return SwarmSecretsSpec(**({"vehicles": 3, "swarm": SWARM} | fields))


def _mode(path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def _cert(path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def _zenoh_config(path) -> dict:
    text = path.read_text()
    assert text.startswith("//")  # a JSON5 comment line, then plain JSON
    return json.loads(text.split("\n", 1)[1])


@pytest.fixture(scope="module", params=["cryptography", "openssl"])
def made(request, tmp_path_factory):
    issuer = CryptographyIssuer() if request.param == "cryptography" else OpensslIssuer()
    spec = _spec(connect=Endpoint("swarm-router.example", 7447), hosts=("127.0.0.1", "router"))
    return init_secrets(tmp_path_factory.mktemp(request.param) / "s", spec, issuer=issuer)


def test_every_secret_is_readable_by_its_owner_only(made: SecretsLayout):
    secret_files = [made.ca_key, made.router_key, made.users_file,
                    *(made.client_key(u) for u in USERS), *(made.client_config(u) for u in USERS),
                    *(made.signing_key(i) for i in (1, 2, 3))]
    assert {_mode(p) for p in secret_files} == {0o600}
    assert _mode(made.root) == 0o700
    public = [made.ca_cert, made.router_cert, made.router_config, made.manifest,
              *(made.client_cert(u) for u in USERS)]
    assert all(_mode(p) & 0o077 == 0o044 for p in public)


def test_each_vehicle_gets_its_own_32_byte_signing_key(made: SecretsLayout):
    keys = [made.signing_key(i).read_bytes() for i in (1, 2, 3)]
    assert [len(k) for k in keys] == [SIGNING_KEY_BYTES] * 3
    assert len(set(keys)) == 3


def test_the_router_certificate_names_every_host_clients_dial_and_chains_to_the_ca(made):
    ca, server = _cert(made.ca_cert), _cert(made.router_cert)
    server.verify_directly_issued_by(ca)
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    sans = server.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert sans.get_values_for_type(x509.IPAddress) == [ipaddress.ip_address("127.0.0.1")]
    assert set(sans.get_values_for_type(x509.DNSName)) == {"router", "swarm-router.example"}
    usage = server.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert list(usage) == [ExtendedKeyUsageOID.SERVER_AUTH]


def test_client_certificates_carry_the_user_name_for_the_acl(made):
    ca = _cert(made.ca_cert)
    for user in USERS:
        cert = _cert(made.client_cert(user))
        cert.verify_directly_issued_by(ca)
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == user
        usage = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert list(usage) == [ExtendedKeyUsageOID.CLIENT_AUTH]


def test_each_client_config_logs_in_with_its_own_password_from_the_router_dictionary(made):
    dictionary = dict(line.split(":", 1) for line in made.users_file.read_text().splitlines())
    assert set(dictionary) == set(USERS)
    assert len(set(dictionary.values())) == len(USERS)
    for user in USERS:
        conf = _zenoh_config(made.client_config(user))
        assert conf["mode"] == "client"
        assert conf["scouting"]["multicast"]["enabled"] is False
        assert conf["connect"]["endpoints"] == ["tls/swarm-router.example:7447"]
        assert conf["transport"]["auth"]["usrpwd"] == {"user": user, "password": dictionary[user]}
    router = _zenoh_config(made.router_config)
    assert router["listen"]["endpoints"] == ["tls/127.0.0.1:7447"]
    assert router["access_control"]["default_permission"] == "deny"


def test_config_root_is_where_the_configs_look_for_their_files(tmp_path):
    layout = init_secrets(tmp_path / "s", _spec(vehicles=1, config_root="/run/swarm-secrets"))
    tls = _zenoh_config(layout.agent_config(1))["transport"]["link"]["tls"]
    assert tls["root_ca_certificate"] == "/run/swarm-secrets/ca.pem"
    assert tls["connect_certificate"] == "/run/swarm-secrets/uav-1/client.pem"
    router = _zenoh_config(layout.router_config)
    assert router["transport"]["auth"]["usrpwd"]["dictionary_file"] == "/run/swarm-secrets/router/users.txt"


@pytest.mark.parametrize("issuer, mtls", [("openssl", True), ("cryptography", False)])
def test_a_swarm_made_by_either_issuer_flies_its_traffic_through_the_router(tmp_path, issuer, mtls):
    spec = _spec(listen=Endpoint("127.0.0.1", free_port()), mtls=mtls)
    layout = init_secrets(tmp_path / "s", spec,
                          issuer=OpensslIssuer() if issuer == "openssl" else CryptographyIssuer())
    assert layout.client_cert("uav-1").exists() == mtls
    router = RouterProcess(layout.router_config)
    try:
        with SwarmBus(str(layout.groundstation_config), swarm=SWARM) as gs, \
                SwarmBus(str(layout.agent_config(2)), swarm=SWARM) as agent:
            seen = Collector()
            gs.on_states(seen)
            seen.repeat_until(lambda: agent.publish(state(2, seq=0)), lambda got: len(got) > 0)
            assert seen.items[0].id == 2
    finally:
        router.stop()


@pytest.mark.parametrize("fields, message", [
    ({"vehicles": 0}, "at least 1"),
    ({"vehicles": 255}, "invalid UAV id 255"),
    ({"swarm": "a/b"}, "invalid swarm name"),
    ({"swarm": "**"}, "invalid swarm name"),
    ({"valid_days": 0}, "at least a day"),
    ({"hosts": ()}, "at least one host"),
])
def test_bad_specs_are_refused_with_a_clear_error(fields, message):
    with pytest.raises(KeysError, match=message):
        _spec(**fields)
    assert issubclass(KeysError, ValueError)


def test_existing_secrets_are_never_overwritten(tmp_path):
    layout = init_secrets(tmp_path / "s", _spec(vehicles=1))
    before = layout.signing_key(1).read_bytes()
    with pytest.raises(KeysError, match="refusing to overwrite"):
        init_secrets(tmp_path / "s", _spec(vehicles=1))
    assert layout.signing_key(1).read_bytes() == before


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "groundstation.cli", "keys", "init", *args],
                          capture_output=True, text=True, timeout=60)


def test_the_cli_writes_a_swarm_and_reports_bad_input_with_exit_code_2(tmp_path):
    done = _cli(str(tmp_path / "s"), "--vehicles", "2", "--swarm", "blue", "--connect", "router:7447")
    assert done.returncode == 0, done.stderr
    manifest = json.loads((tmp_path / "s" / "swarm.json").read_text())
    assert manifest["swarm"] == "blue" and manifest["uav_ids"] == [1, 2]
    assert manifest["router_connect"] == "tls/router:7447"
    assert SecretsLayout(tmp_path / "s").agent_config(2).exists()

    again = _cli(str(tmp_path / "s"), "--vehicles", "2")
    assert again.returncode == 2 and "refusing to overwrite" in again.stderr
    bad = _cli(str(tmp_path / "t"), "--vehicles", "2", "--listen", "no-port")
    assert bad.returncode == 2 and "HOST:PORT" in bad.stderr
    assert not (tmp_path / "t").exists()
