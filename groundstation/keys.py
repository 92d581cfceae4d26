"""Secrets for a secure swarm: certificates, passwords, MAVLink signing keys, Zenoh configs.

`init_secrets(out_dir, spec)` writes, for a swarm of N UAVs (ids 1..N):

- a certificate authority (``ca.pem``; its key ``ca.key`` signs everything else: keep it off
  the vehicles),
- the router's config: TLS listen with a CA-signed server certificate whose SAN holds every
  host clients may dial, a user/password dictionary, and access control that denies by
  default and lets agent I put only its own state/stats keys and hold only its own presence
  token, and lets only the ground station put settings (``cmd/**``) and intruder tracks,
- one client config per agent and one for the ground station (root CA, optional mutual-TLS
  client certificate, user/password), each a full Zenoh JSON5 config for ``--zenoh FILE``,
- one 32-byte MAVLink signing key per vehicle (raw bytes, for ``--signing-key FILE``).

Private keys, passwords and every file holding one are written with mode 0600.
Certificates come from the `cryptography` package when it is importable, else from the
openssl binary; both give the same files.
"""

from __future__ import annotations

import ipaddress
import json
import os
import secrets
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from agent.bus import keys as bus_keys
from agent.bus.zconfig import base_config
from groundstation.errors import GroundStationError

GROUNDSTATION_USER = "groundstation"
SIGNING_KEY_BYTES = 32
# Hosts the router's certificate is valid for unless told otherwise: local runs dial
# 127.0.0.1, containers dial the router by its compose service name.
DEFAULT_HOSTS = ("127.0.0.1", "localhost", "router")
DEFAULT_ROUTER_PORT = 7447


class KeysError(GroundStationError, ValueError):
    """Bad input to `keys init`, or a key/certificate that could not be made."""


def agent_user(uav_id: int) -> str:
    return f"uav-{uav_id}"


# --- where the files go ------------------------------------------------------------------------

@dataclass(frozen=True)
class SecretsLayout:
    """Paths of everything `init_secrets` writes under `root` (readers use the same names)."""

    root: Path

    @property
    def ca_cert(self) -> Path:
        return self.root / "ca.pem"

    @property
    def ca_key(self) -> Path:
        return self.root / "ca.key"

    @property
    def manifest(self) -> Path:
        return self.root / "swarm.json"

    @property
    def router_dir(self) -> Path:
        return self.root / "router"

    @property
    def router_config(self) -> Path:
        return self.router_dir / "router.json5"

    @property
    def router_cert(self) -> Path:
        return self.router_dir / "router.pem"

    @property
    def router_key(self) -> Path:
        return self.router_dir / "router.key"

    @property
    def users_file(self) -> Path:
        return self.router_dir / "users.txt"

    def client_dir(self, user: str) -> Path:
        return self.root / user

    def client_config(self, user: str) -> Path:
        return self.client_dir(user) / "zenoh.json5"

    def client_cert(self, user: str) -> Path:
        return self.client_dir(user) / "client.pem"

    def client_key(self, user: str) -> Path:
        return self.client_dir(user) / "client.key"

    def agent_config(self, uav_id: int) -> Path:
        return self.client_config(agent_user(uav_id))

    @property
    def groundstation_config(self) -> Path:
        return self.client_config(GROUNDSTATION_USER)

    def signing_key(self, uav_id: int | str) -> Path:
        """UAV ``uav_id``'s MAVLink signing key (a str: a pattern such as ``{sysid}``)."""
        return self.root / "mavlink" / f"uav-{uav_id}.key"


# --- what to make ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Endpoint:
    host: str
    port: int

    @classmethod
    def parse(cls, text: str) -> "Endpoint":
        host, sep, port = text.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise KeysError(f"expected HOST:PORT, got {text!r}")
        return cls(host.strip("[]"), int(port))

    def zenoh_tls(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"tls/{host}:{self.port}"


@dataclass(frozen=True)
class SwarmSecretsSpec:
    """What `init_secrets` makes.

    `listen` is where the router listens, `connect` what clients dial (the same unless the
    router sits behind a name, as in compose). `config_root` is the directory path written
    into the configs (default: the output directory itself), for when the directory is
    mounted elsewhere, e.g. into containers. `agents_answer_settings` lets agents answer the
    late joiners' settings query on ``cmd/**``; off by default, because a reply carries a
    setting, and a stolen agent credential could then hand late joiners a forged one.
    """

    vehicles: int
    swarm: str
    hosts: tuple[str, ...] = DEFAULT_HOSTS
    listen: Endpoint = Endpoint("127.0.0.1", DEFAULT_ROUTER_PORT)
    connect: Endpoint | None = None
    mtls: bool = True
    valid_days: int = 365
    agents_answer_settings: bool = False
    config_root: Path | None = None

    def __post_init__(self) -> None:
        if self.vehicles < 1:
            raise KeysError(f"--vehicles must be at least 1, got {self.vehicles}")
        try:
            bus_keys.check_name(self.swarm, "swarm name")
            bus_keys.check_uav_id(self.vehicles)
        except bus_keys.BusKeyError as exc:
            raise KeysError(str(exc)) from None
        if self.valid_days < 1:
            raise KeysError(f"certificates must be valid for at least a day, got {self.valid_days}")
        if not self.hosts:
            raise KeysError("the router certificate needs at least one host")

    @property
    def uav_ids(self) -> tuple[int, ...]:
        return tuple(range(1, self.vehicles + 1))

    @property
    def dial(self) -> Endpoint:
        return self.connect or self.listen

    @property
    def san_hosts(self) -> tuple[str, ...]:
        # Whatever clients dial must be in the certificate, or TLS refuses the name.
        return tuple(dict.fromkeys((*self.hosts, self.dial.host)))


# --- access control ----------------------------------------------------------------------------

def _rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages,
            "key_exprs": key_exprs}


def access_control(spec: SwarmSecretsSpec) -> dict:
    """The router's ACL: default deny; each subject gets only what its role needs.

    Under deny a subscriber needs ingress ``declare_subscriber`` and egress ``put`` (measured,
    RUNTIME-NOTES), so every read right comes as an ingress declare rule and an egress
    delivery rule. Subjects match the usrpwd user name, and with mutual TLS also the client
    certificate's common name, so a password alone does not make an agent.
    """
    s = spec.swarm
    states, presence, regions = bus_keys.all_states(s), bus_keys.all_presence(s), bus_keys.all_regions(s)
    cmds, intruders, everything = bus_keys.all_cmds(s), bus_keys.all_intruders(s), bus_keys.all_swarm(s)
    rules = [
        _rule("agent-read", "ingress", ["declare_subscriber"], [states, cmds, intruders]),
        _rule("agent-presence-read", "ingress",
              ["declare_liveliness_subscriber", "liveliness_query"], [presence, regions]),
        _rule("agent-ask-settings", "ingress", ["query"], [cmds]),
        _rule("agent-deliver", "egress",  # a delete clears an intruder track
              ["put", "delete", "reply"], [states, cmds, intruders]),
        _rule("agent-deliver-presence", "egress", ["liveliness_token"], [presence, regions]),
        # A declared publisher stops sending after its first put unless the router passes it
        # the declarations of matching subscribers, whatever key expression they used (a
        # recorder's is the whole swarm); a querier's matching status needs the queryables'.
        # Declarations tell who listens, not what is said.
        _rule("agent-see-readers", "egress", ["declare_subscriber"], [everything]),
        _rule("agent-see-settings-sources", "egress", ["declare_queryable"], [cmds]),
        _rule("gs-write", "ingress", ["put", "delete"], [cmds, intruders]),
        _rule("gs-read", "ingress",
              ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query"],
              [everything]),
        _rule("gs-answer-settings", "ingress", ["declare_queryable", "reply"], [cmds]),
        _rule("gs-answer-settings-out", "egress", ["query"], [cmds]),
        _rule("gs-deliver", "egress",
              ["put", "delete", "reply", "liveliness_token", "declare_subscriber",
               "declare_queryable"], [everything]),
    ]
    subjects = [_subject(GROUNDSTATION_USER, spec.mtls)]
    policies = [{"id": "groundstation", "subjects": [GROUNDSTATION_USER],
                 "rules": [r["id"] for r in rules if r["id"].startswith("gs-")]}]
    shared_agent_rules = [r["id"] for r in rules if r["id"].startswith("agent-")]
    if spec.agents_answer_settings:
        rules += [
            _rule("agent-answer-settings", "ingress", ["declare_queryable", "reply"], [cmds]),
            _rule("agent-answer-settings-out", "egress", ["query"], [cmds]),
        ]
        shared_agent_rules += ["agent-answer-settings", "agent-answer-settings-out"]
    for uav_id in spec.uav_ids:
        user = agent_user(uav_id)
        own = f"{user}-own"
        rules.append(_rule(own, "ingress", ["put"],
                           [bus_keys.state_key(s, uav_id), bus_keys.stats_key(s, uav_id)]))
        rules.append(_rule(f"{user}-presence", "ingress", ["liveliness_token"],
                           [bus_keys.presence_key(s, uav_id), bus_keys.own_regions(s, uav_id)]))
        # it carries missions to its own vehicle: it hears the ground station's queries on
        # its own mission key and may answer there only (the ground station may query any)
        mission = bus_keys.mission_key(s, uav_id)
        rules.append(_rule(f"{user}-mission", "ingress", ["declare_queryable", "reply"], [mission]))
        rules.append(_rule(f"{user}-mission-out", "egress", ["query"], [mission]))
        subjects.append(_subject(user, spec.mtls))
        policies.append({"id": user, "subjects": [user],
                         "rules": [own, f"{user}-presence", f"{user}-mission", f"{user}-mission-out",
                                   *shared_agent_rules]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def _subject(user: str, mtls: bool) -> dict:
    subject: dict = {"id": user, "usernames": [user]}
    if mtls:
        subject["cert_common_names"] = [user]
    return subject


# --- Zenoh configs -----------------------------------------------------------------------------

def router_config(spec: SwarmSecretsSpec, layout: SecretsLayout) -> dict:
    tls = {"listen_private_key": str(layout.router_key),
           "listen_certificate": str(layout.router_cert)}
    if spec.mtls:
        tls |= {"enable_mtls": True, "root_ca_certificate": str(layout.ca_cert)}
    conf = base_config("router")
    conf["listen"] = {"endpoints": [spec.listen.zenoh_tls()]}
    conf["transport"] |= {"link": {"tls": tls},
                          "auth": {"usrpwd": {"dictionary_file": str(layout.users_file)}}}
    conf["access_control"] = access_control(spec)
    return conf


def client_config(spec: SwarmSecretsSpec, layout: SecretsLayout, user: str, password: str) -> dict:
    tls: dict = {"root_ca_certificate": str(layout.ca_cert)}
    if spec.mtls:
        tls |= {"enable_mtls": True, "connect_private_key": str(layout.client_key(user)),
                "connect_certificate": str(layout.client_cert(user))}
    conf = base_config("client")
    conf["connect"] = {"endpoints": [spec.dial.zenoh_tls()]}
    conf["transport"] |= {"link": {"tls": tls},
                          "auth": {"usrpwd": {"user": user, "password": password}}}
    return conf


# --- certificates ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Leaf:
    """A certificate to issue from the CA: a server one carries the router's host names."""

    common_name: str
    cert: Path
    key: Path
    sans: tuple[str, ...] = ()
    server: bool = False


class Issuer(Protocol):
    def make_ca(self, cert: Path, key: Path, common_name: str, valid_days: int) -> None: ...

    def make_leaf(self, ca_cert: Path, ca_key: Path, leaf: Leaf, valid_days: int) -> None: ...


def write_private(path: Path, data: bytes) -> None:
    """Write a secret: created 0600 from the start, never readable by others even briefly."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _write_public(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    path.chmod(0o644)


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


class CryptographyIssuer:
    """ECDSA P-256 certificates made in-process with the `cryptography` package."""

    def __init__(self) -> None:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

        self._x509, self._hashes, self._ser, self._ec = x509, hashes, serialization, ec
        self._eku, self._name_oid = ExtendedKeyUsageOID, NameOID

    def _new_key(self, path: Path):
        key = self._ec.generate_private_key(self._ec.SECP256R1())
        write_private(path, key.private_bytes(self._ser.Encoding.PEM, self._ser.PrivateFormat.PKCS8,
                                              self._ser.NoEncryption()))
        return key

    def _name(self, common_name: str):
        return self._x509.Name([self._x509.NameAttribute(self._name_oid.COMMON_NAME, common_name)])

    def _builder(self, subject, issuer, public_key, valid_days: int):
        import datetime as dt

        now = dt.datetime.now(dt.timezone.utc)
        return (self._x509.CertificateBuilder().subject_name(subject).issuer_name(issuer)
                .public_key(public_key).serial_number(self._x509.random_serial_number())
                .not_valid_before(now - dt.timedelta(minutes=5))
                .not_valid_after(now + dt.timedelta(days=valid_days)))

    def make_ca(self, cert: Path, key: Path, common_name: str, valid_days: int) -> None:
        x509 = self._x509
        ca_key = self._new_key(key)
        name = self._name(common_name)
        built = (self._builder(name, name, ca_key.public_key(), valid_days)
                 .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
                 .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                              key_encipherment=False, data_encipherment=False,
                                              key_agreement=False, key_cert_sign=True,
                                              crl_sign=True, encipher_only=False,
                                              decipher_only=False), critical=True)
                 .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()),
                                critical=False)
                 .sign(ca_key, self._hashes.SHA256()))
        _write_public(cert, built.public_bytes(self._ser.Encoding.PEM))

    def make_leaf(self, ca_cert: Path, ca_key: Path, leaf: Leaf, valid_days: int) -> None:
        x509 = self._x509
        ca = x509.load_pem_x509_certificate(ca_cert.read_bytes())
        signer = self._ser.load_pem_private_key(ca_key.read_bytes(), password=None)
        key = self._new_key(leaf.key)
        usage = self._eku.SERVER_AUTH if leaf.server else self._eku.CLIENT_AUTH
        builder = (self._builder(self._name(leaf.common_name), ca.subject, key.public_key(), valid_days)
                   .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                   .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
                   .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                       signer.public_key()), critical=False))
        if leaf.sans:
            names = [x509.IPAddress(ipaddress.ip_address(h)) if _is_ip(h) else x509.DNSName(h)
                     for h in leaf.sans]
            builder = builder.add_extension(x509.SubjectAlternativeName(names), critical=False)
        _write_public(leaf.cert, builder.sign(signer, self._hashes.SHA256())
                      .public_bytes(self._ser.Encoding.PEM))


class OpensslIssuer:
    """The same certificates made by the openssl command-line tool."""

    def __init__(self, binary: str = "openssl") -> None:
        found = shutil.which(binary)
        if found is None:
            raise KeysError("neither the cryptography package nor an openssl binary is available")
        self._openssl = found

    def _run(self, *args: str, stdin: bytes | None = None) -> bytes:
        done = subprocess.run([self._openssl, *args], input=stdin, capture_output=True, check=False)
        if done.returncode != 0:
            raise KeysError(f"openssl {args[0]} failed: {done.stderr.decode(errors='replace').strip()}")
        return done.stdout

    def _new_key(self, path: Path) -> None:
        write_private(path, self._run("genpkey", "-algorithm", "EC",
                                      "-pkeyopt", "ec_paramgen_curve:P-256"))

    def _sign(self, csr: bytes, cert: Path, extensions: str, valid_days: int,
              ca: tuple[Path, Path] | None, self_key: Path | None) -> None:
        with tempfile.TemporaryDirectory() as tmp:
            ext = Path(tmp) / "ext.cnf"
            ext.write_text("[v3]\n" + extensions)
            signer = (["-CA", str(ca[0]), "-CAkey", str(ca[1]), "-set_serial",
                       str(secrets.randbits(63))] if ca else ["-signkey", str(self_key)])
            out = self._run("x509", "-req", "-sha256", "-days", str(valid_days), *signer,
                            "-extfile", str(ext), "-extensions", "v3", stdin=csr)
        _write_public(cert, out)

    def make_ca(self, cert: Path, key: Path, common_name: str, valid_days: int) -> None:
        self._new_key(key)
        csr = self._run("req", "-new", "-key", str(key), "-subj", f"/CN={common_name}")
        self._sign(csr, cert, "basicConstraints=critical,CA:TRUE,pathlen:0\n"
                   "keyUsage=critical,keyCertSign,cRLSign\nsubjectKeyIdentifier=hash\n",
                   valid_days, ca=None, self_key=key)

    def make_leaf(self, ca_cert: Path, ca_key: Path, leaf: Leaf, valid_days: int) -> None:
        self._new_key(leaf.key)
        csr = self._run("req", "-new", "-key", str(leaf.key), "-subj", f"/CN={leaf.common_name}")
        ext = ("basicConstraints=critical,CA:FALSE\nauthorityKeyIdentifier=keyid\n"
               f"extendedKeyUsage={'serverAuth' if leaf.server else 'clientAuth'}\n")
        if leaf.sans:
            ext += "subjectAltName=" + ",".join(
                f"IP:{h}" if _is_ip(h) else f"DNS:{h}" for h in leaf.sans) + "\n"
        self._sign(csr, leaf.cert, ext, valid_days, ca=(ca_cert, ca_key), self_key=None)


def default_issuer() -> Issuer:
    try:
        return CryptographyIssuer()
    except ImportError:
        return OpensslIssuer()


# --- the whole set -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Credentials:
    """Who may log in to the router: user name -> password (written only to 0600 files)."""

    passwords: dict[str, str] = field(default_factory=dict)

    @classmethod
    def fresh(cls, users: list[str]) -> "Credentials":
        return cls({user: secrets.token_urlsafe(24) for user in users})

    def dictionary(self) -> bytes:
        return "".join(f"{user}:{pw}\n" for user, pw in self.passwords.items()).encode()


def _write_config(path: Path, config: dict, secret: bool) -> None:
    text = ("// Generated by `groundstation keys init`; a full Zenoh config for --zenoh FILE.\n"
            + json.dumps(config, indent=2) + "\n").encode()
    (write_private if secret else _write_public)(path, text)


def init_secrets(out_dir: Path, spec: SwarmSecretsSpec, issuer: Issuer | None = None) -> SecretsLayout:
    """Make every secret and config of `spec` under `out_dir`, which must be new or empty."""
    out_dir = Path(out_dir)
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise KeysError(f"{out_dir} exists and is not an empty directory; refusing to overwrite secrets")
    out_dir.mkdir(parents=True, exist_ok=True)
    out_dir.chmod(0o700)
    issuer = issuer or default_issuer()
    layout = SecretsLayout(out_dir.resolve())
    # Paths inside the configs: where the directory will be seen by the processes using them.
    seen = SecretsLayout(Path(spec.config_root) if spec.config_root else layout.root)

    issuer.make_ca(layout.ca_cert, layout.ca_key, f"{spec.swarm} swarm CA", spec.valid_days)
    issuer.make_leaf(layout.ca_cert, layout.ca_key,
                     Leaf("router", layout.router_cert, layout.router_key, spec.san_hosts, server=True),
                     spec.valid_days)
    users = [GROUNDSTATION_USER, *(agent_user(i) for i in spec.uav_ids)]
    creds = Credentials.fresh(users)
    write_private(layout.users_file, creds.dictionary())
    _write_config(layout.router_config, router_config(spec, seen), secret=False)
    for user in users:
        if spec.mtls:
            issuer.make_leaf(layout.ca_cert, layout.ca_key,
                             Leaf(user, layout.client_cert(user), layout.client_key(user)),
                             spec.valid_days)
        _write_config(layout.client_config(user),
                      client_config(spec, seen, user, creds.passwords[user]), secret=True)
    for uav_id in spec.uav_ids:
        write_private(layout.signing_key(uav_id), secrets.token_bytes(SIGNING_KEY_BYTES))
    manifest = {"swarm": spec.swarm, "uav_ids": list(spec.uav_ids), "mtls": spec.mtls,
                "router_listen": spec.listen.zenoh_tls(), "router_connect": spec.dial.zenoh_tls(),
                "agents_answer_settings": spec.agents_answer_settings}
    _write_public(layout.manifest, (json.dumps(manifest, indent=2) + "\n").encode())
    return layout
