"""Who may connect to the stack's router, and what each identity may publish and read.

**Authentication** is zenoh's user/password (``transport/auth/usrpwd``): the router holds a
dictionary of every identity's password, each process only its own, in a file that only its
user can read (:class:`AccessFolder`: the folder 0700, every file 0600). One identity per
service, named as its liveliness token, plus :data:`~eaog.protocol.keys.OPERATOR` (the
operator's tools) and :data:`~eaog.protocol.keys.SUPERVISOR`. Passwords are new at every
start of a stack.

**Access control** is zenoh's ``access_control`` with ``default_permission = "deny"``,
generated here from the key table (``protocol/keys.py``) rather than written by hand, so the
table that names the owner and the callers of each key is what the router enforces:

- ``put`` (ingress): a request only by its callers, a reply or a topic only by its owner;
- ``declare_subscriber`` (ingress) and ``put`` (egress): a request only by its owner, a reply
  only by its callers, a topic by its readers; every key by the observers (the recorder,
  which records everything, and the operator, who watches);
- liveliness: each identity declares only its own token; everyone may watch the tokens.

Two facts of zenoh 1.10 (verified here) shape the rules. A declared publisher sends only
after it has heard of a matching subscriber, and the router checks a subscription it
forwards against the *publisher's* egress rules with the subscription's own key expression
(``eaog/**`` for the recorder): so every identity may hear of every subscription (egress
``declare_subscriber`` on ``eaog/**``), which reveals which keys are read, never a payload.
And the ACL acts in the router only: within one session nothing is filtered.
"""

from __future__ import annotations

import ipaddress
import json
import os
import re
import secrets
import shutil
import stat
import string
import subprocess
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import msgspec

from eaog.protocol import keys
from eaog.protocol.keys import Channel, Pattern

#: Where a client's credentials file comes from when no ``--credentials`` flag names it.
CREDENTIALS_ENV: Final = "EAOG_CREDENTIALS"
#: Where a client's TLS root certificate comes from when no ``--tls-root-ca`` names it.
TLS_ROOT_CA_ENV: Final = "EAOG_TLS_ROOT_CA"
#: The router's files inside an access folder.
USERS_FILE: Final = "users.txt"
ACL_FILE: Final = "acl.json"
CA_FILE: Final = "ca.pem"
ROUTER_CERT: Final = "router.pem"
ROUTER_KEY: Final = "router.key"
#: How long the stack's certificates hold (a kept folder's too): delete the folder to renew.
_CERT_DAYS: Final = 365
_IDENTITIES: Final = "identities"
#: An identity is a user name in zenoh's dictionary (``user:password`` lines) and a key
#: segment: no ``:``, ``/``, wildcards or spaces.
_IDENTITY: Final = re.compile(r"[A-Za-z0-9_-]+\Z")
_ALL: Final = f"{keys.ROOT}/**"

if TYPE_CHECKING:  # config imports this module: only the type here
    from eaog.services.transport.config import TransportConfig


class AccessError(ValueError):
    """Credentials or an access folder that cannot be used as they are (the message says
    which file and why)."""


# --- grants from the key table ---------------------------------------------------------------


@dataclass(frozen=True)
class Grants:
    """What one identity may do: publish on ``publish``, read ``read`` (key expressions),
    declare the liveliness tokens ``tokens`` (a service its own; a link its services')."""

    identity: str
    publish: tuple[str, ...]
    read: tuple[str, ...]
    tokens: tuple[str, ...]


def template_fields(identity: str, template: str) -> dict[str, str] | None:
    """The fields for which the owner/caller ``template`` names ``identity``
    (``motion_planner_{robot}_{agent}`` names ``motion_planner_pr2_right_arm`` with
    robot=pr2, agent=right_arm: a robot id has no ``_``)."""
    pattern = ""
    for literal, name, _, _ in string.Formatter().parse(template):
        pattern += re.escape(literal)
        if name:
            pattern += f"(?P<{name}>{keys.FIELD_PATTERNS.get(name, '[A-Za-z0-9_.-]+')})"
    found = re.fullmatch(pattern, identity)
    return None if found is None else found.groupdict()


def _key_expr(channel: Channel[Any], fields: Mapping[str, str]) -> str:
    """The channel's keys for ``fields``; a placeholder they leave open is ``*``."""
    return channel.template.format(**{f: fields.get(f, "*") for f in channel.fields})


def grants(identity: str) -> Grants:
    """What the key table lets ``identity`` publish and read."""
    publish: list[str] = []
    read: list[str] = []
    for channel in keys.CHANNELS:
        owned = template_fields(identity, channel.owner)
        if channel.pattern is Pattern.REQUEST:
            rpc = keys.RPC_BY_NAME[channel.name.removesuffix("_req")]
            for caller in rpc.callers:
                fields = template_fields(identity, caller)
                if fields is not None:
                    publish.append(_key_expr(channel, fields))
            if owned is not None:
                read.append(_key_expr(channel, owned))
        elif channel.pattern is Pattern.REPLY:
            rpc = keys.RPC_BY_NAME[channel.name.removesuffix("_rep")]
            if owned is not None:
                publish.append(_key_expr(channel, owned))
            for caller in rpc.callers:
                if template_fields(identity, caller) is not None:
                    read.append(_key_expr(channel, {}))
        else:
            if owned is not None:
                publish.append(_key_expr(channel, owned))
            readers = getattr(channel, "readers", ())
            if any(template_fields(identity, reader) is not None for reader in readers):
                read.append(_key_expr(channel, {}))
    if identity in keys.OBSERVERS:
        read = [_ALL]
    return Grants(identity, tuple(dict.fromkeys(publish)), tuple(dict.fromkeys(read)),
                  (keys.ALIVE.key(service=identity),))


def link_grants(link: str, members: Iterable[str]) -> Grants:
    """What the router of another host, joined to this one as ``link``, may do: what the
    services behind it (``members``) may, together. This router sees one session for all
    of them (a robot's driver and motion planners behind the robot's own router), so what
    each may publish and read is checked here as a whole, never beyond it."""
    each = [grants(member) for member in members]
    return Grants(link, tuple(dict.fromkeys(k for g in each for k in g.publish)),
                  tuple(dict.fromkeys(k for g in each for k in g.read)),
                  tuple(dict.fromkeys(t for g in each for t in g.tokens)))


#: The key suffixes of zenoh.ext's advanced publishers (history, tokens, heartbeats).
_ADV = "@adv/**"
_ADV_PUB = "@adv/pub/**"


def access_control(identities: Iterable[str],
                   links: Mapping[str, Iterable[str]] | None = None) -> dict[str, Any]:
    """Zenoh's ``access_control`` section for a stack of ``identities`` (default deny);
    ``links``: the identities among them that are other routers' links, each with the
    services behind it (:func:`link_grants`)."""
    links = links or {}
    rules: list[dict[str, Any]] = [
        _rule("hear-subscriptions", "egress", ["declare_subscriber"], [_ALL]),
        _rule("watch-tokens", "ingress", ["declare_liveliness_subscriber", "liveliness_query"],
              [keys.ALIVE.wildcard()]),
        _rule("see-tokens", "egress", ["liveliness_token", "reply"], [keys.ALIVE.wildcard()]),
    ]
    shared = [rule["id"] for rule in rules]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for identity in dict.fromkeys(identities):
        _check_identity(identity)
        grant = link_grants(identity, links[identity]) if identity in links \
            else grants(identity)
        own = [_rule(f"{identity}:token", "ingress", ["liveliness_token"], list(grant.tokens))]
        if grant.publish:
            own += [_rule(f"{identity}:publish", "ingress", ["put"], list(grant.publish))]
        if grant.publish:
            # Its publishers' history (zenoh.ext): each keeps its last samples behind a
            # queryable and a token on KEY/@adv/pub/ZID/EID/_, says on the same key what it
            # published (heartbeats), and answers the recorder's queries with the samples,
            # which travel on their own keys: all of it on its own keys only.
            history = [f"{key}/{_ADV_PUB}" for key in grant.publish]
            own += [_rule(f"{identity}:history", "ingress",
                          ["declare_queryable", "liveliness_token", "put"], history),
                    _rule(f"{identity}:history-asked", "egress", ["query"],
                          [f"{key}/{_ADV}" for key in grant.publish]),
                    _rule(f"{identity}:history-answers", "ingress", ["reply"],
                          list(grant.publish))]
        if grant.read:
            own += [_rule(f"{identity}:subscribe", "ingress", ["declare_subscriber"],
                          list(grant.read)),
                    _rule(f"{identity}:receive", "egress", ["put"], list(grant.read))]
        if identity in keys.OBSERVERS:
            # It recovers what it missed: asks every publisher's history, watches the
            # publishers' tokens and heartbeats, receives the samples they answer with.
            adv = [f"{_ALL}/{_ADV}"]
            own += [_rule(f"{identity}:recover", "ingress",
                          ["query", "declare_liveliness_subscriber", "liveliness_query",
                           "declare_subscriber"], adv),
                    # ...and, when it is a router's link (a ground station), hears of the
                    # histories (queryables) so that its queries are routed to them.
                    _rule(f"{identity}:recovered", "egress",
                          ["liveliness_token", "put", "reply", "declare_queryable"], adv),
                    _rule(f"{identity}:recovered-samples", "egress", ["reply"], [_ALL])]
        rules += own
        subjects.append({"id": identity, "usernames": [identity]})
        policies.append({"id": identity, "subjects": [identity],
                         "rules": shared + [rule["id"] for rule in own]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def _rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages,
            "key_exprs": key_exprs}


def _check_identity(identity: str) -> None:
    if not _IDENTITY.match(identity):
        raise AccessError(f"identity {identity!r} is not a plain name (letters, digits, _ -)")


# --- credentials files -----------------------------------------------------------------------


@dataclass(frozen=True)
class Credentials:
    user: str
    password: str = ""

    def __repr__(self) -> str:  # never print a password
        return f"Credentials(user={self.user!r})"


def read_credentials(path: str | os.PathLike[str]) -> Credentials:
    """The ``user:password`` of a credentials file, refusing one that others may read
    (as ssh refuses such a private key)."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise AccessError(f"credentials {path}: no such file (`eaog up` makes a stack's "
                          f"credentials; copy its access folder whole to another host)"
                          ) from None
    except OSError as exc:
        raise AccessError(f"credentials {path}: {exc.strerror or exc}") from exc
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise AccessError(f"credentials {path}: readable by others (mode "
                          f"{stat.S_IMODE(mode):04o}); chmod 600 it")
    user, sep, password = text.strip().partition(":")
    if not sep or not user or not password or "\n" in password:
        raise AccessError(f"credentials {path}: expected one line USER:PASSWORD")
    _check_identity(user)
    return Credentials(user, password)


def _write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` created 0600 (never briefly readable by others)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as out:
        out.write(text)


class AccessFolder:
    """A stack's credentials and the router's files, in one private folder:

    - ``users.txt``: every identity's ``user:password`` (the router's dictionary);
    - ``acl.json``: the router's access control, generated from the key table;
    - ``identities/NAME``: one identity's ``NAME:password``, handed to that process only.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)

    @classmethod
    def create(cls, path: str | os.PathLike[str], identities: Iterable[str],
               tls_hosts: Iterable[str] = (),
               links: Mapping[str, Iterable[str]] | None = None) -> AccessFolder:
        """New passwords for ``identities`` and the ``links`` of other hosts' routers
        (replacing a previous folder's); with ``tls_hosts`` (the router's addresses) a new
        CA and the router's certificate for them as well."""
        folder = cls(path)
        names = list(dict.fromkeys([*identities, *(links or {})]))
        for name in names:
            _check_identity(name)
        acl = access_control(names, links)
        folder.path.mkdir(mode=0o700, parents=True, exist_ok=True)
        os.chmod(folder.path, 0o700)  # mkdir's mode is masked by the umask
        mine = folder.path / _IDENTITIES
        if mine.exists():
            shutil.rmtree(mine)
        mine.mkdir(mode=0o700)
        passwords = {name: secrets.token_urlsafe(24) for name in names}
        for name, password in passwords.items():
            _write_private(mine / name, f"{name}:{password}\n")
        _write_private(folder.users, "".join(f"{n}:{p}\n" for n, p in passwords.items()))
        _write_private(folder.acl, json.dumps(acl, indent=1) + "\n")
        hosts = list(dict.fromkeys(tls_hosts))
        for stale in (folder.ca, folder.router_certificate, folder.router_key):
            stale.unlink(missing_ok=True)
        if hosts:
            _make_certificates(folder, hosts)
        return folder

    @classmethod
    def kept(cls, path: str | os.PathLike[str], identities: Iterable[str],
             tls_hosts: Iterable[str] = (),
             links: Mapping[str, Iterable[str]] | None = None) -> tuple[AccessFolder, bool]:
        """The folder at ``path`` as it is (its ACL made anew from the key table) when it
        admits every one of ``identities`` and, with ``tls_hosts``, holds the router's
        certificate; a new one when there is none. Returns the folder and whether it was
        made. A folder that lacks an identity is refused, never silently replaced: other
        hosts hold copies of it."""
        folder = cls(path)
        if not folder.users.is_file():
            return cls.create(path, identities, tls_hosts, links), True
        have = [line.partition(":")[0] for line in
                folder.users.read_text(encoding="utf-8").splitlines() if line.strip()]
        missing = sorted({*identities, *(links or {})} - set(have))
        if missing:
            raise AccessError(f"{folder.path} admits no {', '.join(missing)}: delete it to "
                              "make a new one (then copy it to the other hosts again)")
        if list(tls_hosts) and not folder.router_certificate.is_file():
            raise AccessError(f"{folder.path} holds no router certificate for TLS: delete it "
                              "to make a new one (then copy it to the other hosts again)")
        _write_private(folder.acl, json.dumps(access_control(have, links), indent=1) + "\n")
        return folder, False

    @property
    def ca(self) -> Path:
        """The stack's CA certificate (TLS): what every client verifies the router with."""
        return self.path / CA_FILE

    @property
    def router_certificate(self) -> Path:
        return self.path / ROUTER_CERT

    @property
    def router_key(self) -> Path:
        return self.path / ROUTER_KEY

    @property
    def users(self) -> Path:
        return self.path / USERS_FILE

    @property
    def acl(self) -> Path:
        return self.path / ACL_FILE

    def credentials(self, identity: str) -> Path:
        """The file of ``identity``'s credentials (:func:`read_credentials` says when it is
        missing or unsafe)."""
        _check_identity(identity)
        return self.path / _IDENTITIES / identity

    def remove(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)


def _make_certificates(folder: AccessFolder, hosts: list[str]) -> None:
    """A CA of the stack's own and the router's certificate for ``hosts`` (IP addresses or
    names), made with the ``openssl`` command; the CA's key is destroyed once it signed, so
    no further certificate can be made from this folder."""
    openssl = shutil.which("openssl")
    if openssl is None:
        raise AccessError("TLS needs the openssl command (apt-get install openssl)")
    names = []
    for host in hosts:
        try:
            ipaddress.ip_address(host)
            names.append(f"IP:{host}")
        except ValueError:
            names.append(f"DNS:{host}")
    with tempfile.TemporaryDirectory(dir=folder.path) as work:
        ca_key, csr, ext = Path(work) / "ca.key", Path(work) / "router.csr", Path(work) / "ext"
        ext.write_text(f"subjectAltName={','.join(names)}\nbasicConstraints=CA:FALSE\n"
                       "keyUsage=digitalSignature,keyEncipherment\n"
                       "extendedKeyUsage=serverAuth\n", encoding="ascii")
        ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
        steps = [
            [openssl, "req", "-x509", *ec, "-keyout", str(ca_key), "-out", str(folder.ca),
             "-days", str(_CERT_DAYS), "-subj", "/CN=eaog stack CA"],
            [openssl, "req", *ec, "-keyout", str(folder.router_key), "-out", str(csr),
             "-subj", "/CN=eaog router"],
            [openssl, "x509", "-req", "-in", str(csr), "-CA", str(folder.ca), "-CAkey",
             str(ca_key), "-CAserial", str(Path(work) / "ca.srl"), "-CAcreateserial",
             "-out", str(folder.router_certificate), "-days", str(_CERT_DAYS),
             "-extfile", str(ext)],
        ]
        old = os.umask(0o077)  # every key and certificate made 0600
        try:
            for step in steps:
                done = subprocess.run(step, capture_output=True, text=True, timeout=60,
                                      check=False)
                if done.returncode != 0:
                    raise AccessError(f"openssl failed making the stack's certificates: "
                                      f"{done.stderr.strip()[-300:]}")
        finally:
            os.umask(old)


def joining(config: TransportConfig, folder: AccessFolder, identity: str) -> TransportConfig:
    """``config`` with what ``identity`` needs to join the stack of ``folder``: its
    credentials, and the stack's CA when it connects over TLS."""
    changes: dict[str, str] = {"credentials": str(folder.credentials(identity))}
    if any(e.startswith("tls/") for e in config.connect_endpoints):
        changes["tls_root_ca"] = str(folder.ca)
    return msgspec.structs.replace(config, **changes)


def default_folder(endpoint: str, kind: str = "access") -> Path:
    """Where ``eaog up`` keeps a folder of the stack whose router is ``endpoint``:
    ``$XDG_STATE_HOME/eaog/KIND/HOST_PORT`` (``~/.local/state`` when unset). ``access``
    is where the operator's tools look for their credentials; ``state`` is what services
    keep for their restarts."""
    state = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", endpoint.partition("/")[2] or endpoint)
    return Path(state) / "eaog" / kind / name


def operator_config(endpoint: str, base: TransportConfig | None = None) -> TransportConfig:
    """How the operator's tools join the stack at ``endpoint``: ``base``'s credentials if it
    has some, else ``$EAOG_CREDENTIALS`` (and ``$EAOG_TLS_ROOT_CA``), else the operator's in
    the stack's default access folder (where ``eaog up`` made it), else none."""
    from eaog.services.transport.config import TransportConfig

    config = msgspec.structs.replace(base or TransportConfig(), connect=(endpoint,))
    if config.credentials is not None:
        return config
    named = os.environ.get(CREDENTIALS_ENV)
    if named:
        root_ca = os.environ.get(TLS_ROOT_CA_ENV) or config.tls_root_ca
        return msgspec.structs.replace(config, credentials=named, tls_root_ca=root_ca)
    folder = AccessFolder(default_folder(endpoint))
    if folder.credentials(keys.OPERATOR).is_file():
        return joining(config, folder, keys.OPERATOR)
    return config
