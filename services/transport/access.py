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

import json
import os
import re
import secrets
import shutil
import stat
import string
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from eaog.protocol import keys
from eaog.protocol.keys import Channel, Pattern

#: Where a client's credentials file comes from when no ``--credentials`` flag names it.
CREDENTIALS_ENV: Final = "EAOG_CREDENTIALS"
#: The router's files inside an access folder.
USERS_FILE: Final = "users.txt"
ACL_FILE: Final = "acl.json"
_IDENTITIES: Final = "identities"
#: An identity is a user name in zenoh's dictionary (``user:password`` lines) and a key
#: segment: no ``:``, ``/``, wildcards or spaces.
_IDENTITY: Final = re.compile(r"[A-Za-z0-9_-]+\Z")
_ALL: Final = f"{keys.ROOT}/**"


class AccessError(ValueError):
    """Credentials or an access folder that cannot be used as they are (the message says
    which file and why)."""


# --- grants from the key table ---------------------------------------------------------------


@dataclass(frozen=True)
class Grants:
    """What one identity may do: publish on ``publish``, read ``read`` (key expressions),
    declare the liveliness token ``token``."""

    identity: str
    publish: tuple[str, ...]
    read: tuple[str, ...]
    token: str


def template_fields(identity: str, template: str) -> dict[str, str] | None:
    """The fields for which the owner/caller ``template`` names ``identity``
    (``motion_planner_{agent}`` names ``motion_planner_right_arm`` with agent=right_arm)."""
    pattern = ""
    for literal, name, _, _ in string.Formatter().parse(template):
        pattern += re.escape(literal)
        if name:
            pattern += f"(?P<{name}>[A-Za-z0-9_.-]+)"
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
                  keys.ALIVE.key(service=identity))


def access_control(identities: Iterable[str]) -> dict[str, Any]:
    """Zenoh's ``access_control`` section for a stack of ``identities`` (default deny)."""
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
        grant = grants(identity)
        own = [_rule(f"{identity}:token", "ingress", ["liveliness_token"], [grant.token])]
        if grant.publish:
            own += [_rule(f"{identity}:publish", "ingress", ["put"], list(grant.publish))]
        if grant.read:
            own += [_rule(f"{identity}:subscribe", "ingress", ["declare_subscriber"],
                          list(grant.read)),
                    _rule(f"{identity}:receive", "egress", ["put"], list(grant.read))]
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
    def create(cls, path: str | os.PathLike[str], identities: Iterable[str]) -> AccessFolder:
        """New passwords for ``identities`` (replacing a previous folder's)."""
        folder = cls(path)
        names = list(dict.fromkeys(identities))
        for name in names:
            _check_identity(name)
        acl = access_control(names)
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
        return folder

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


def default_folder(endpoint: str) -> Path:
    """Where ``eaog up`` keeps the access folder of a stack whose router is ``endpoint``,
    and where the operator's tools look for it: ``$XDG_STATE_HOME/eaog/access/HOST_PORT``
    (``~/.local/state`` when unset)."""
    state = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", endpoint.partition("/")[2] or endpoint)
    return Path(state) / "eaog" / "access" / name


def operator_credentials(endpoint: str) -> Path | None:
    """The operator's credentials for the stack at ``endpoint``: ``$EAOG_CREDENTIALS``,
    else the stack's default access folder's, else None."""
    named = os.environ.get(CREDENTIALS_ENV)
    if named:
        return Path(named)
    path = default_folder(endpoint) / _IDENTITIES / keys.OPERATOR
    return path if path.is_file() else None
