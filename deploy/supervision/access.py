"""What a stack's children are let in with and keep: the access folder (credentials of
every identity, the router's ACL and, over TLS, its certificate), made new at every start
or checked, and the state folder (what the services keep for their restarts, the
supervisor's pid, its count of resets). Apart from the supervisor, which only says when:
this is where each child's environment and every client's session config come from.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Final

from eaog.deploy.profile import ROUTER, ProfileSpec, expand
from eaog.deploy.supervision.child import Say
from eaog.deploy.supervision.errors import StackFailed
from eaog.protocol import keys
from eaog.services.persist import STATE_DIR_ENV, Tally
from eaog.services.transport import TransportConfig, heartbeat
from eaog.services.transport.access import (
    CREDENTIALS_ENV,
    TLS_ROOT_CA_ENV,
    AccessError,
    AccessFolder,
    default_folder,
    joining,
    read_credentials,
)

#: Files of the state folder: the supervisor's pid, and how many resets it has done.
SUPERVISOR_PID: Final = "supervisor.pid"
RESETS: Final = "resets"


def _host(endpoint: str) -> str:
    """``tls/192.168.10.2:7447`` -> ``192.168.10.2``."""
    return endpoint.partition("/")[2].rsplit(":", 1)[0].strip("[]")


class StackAccess:
    """One stack's access folder and state folder, by its router's endpoint: prepared at
    the start (:meth:`prepare_access`, :meth:`prepare_state`), removed at the stop
    (:meth:`remove`) where this run made them."""

    def __init__(self, profile: ProfileSpec, values: Mapping[str, str]) -> None:
        """``values``: every placeholder's value, for the profile's environment additions."""
        self.endpoint = profile.router.endpoint
        self._values = values
        #: Whether the router is ours (not ``router.external``), and its folder named in the
        #: profile (kept for other hosts) rather than made new at every start.
        self._router_ours = not profile.router.external
        self._folder_kept = profile.router.access is not None
        #: The stack's credentials and the router's ACL: made at every start by a
        #: supervisor that runs the router; an external router's folder is copied here.
        self.folder = AccessFolder(profile.router.access or default_folder(self.endpoint))
        #: What the services keep for their restarts (the robot's world): one folder per
        #: stack, made empty at the start, removed at the stop.
        self.state_dir = default_folder(self.endpoint, "state")
        self.identities = [keys.SUPERVISOR, keys.OPERATOR,
                           *(s.token for s in profile.services), *profile.router.identities]
        #: Other hosts' routers joining this one, with the services behind each.
        self.links = dict(profile.router.links)
        if profile.router.access is None and not profile.router.external and \
                keys.CONSOLE not in self.identities:
            # Passwords new at every start: the operator may start a console by hand on a
            # stack brought up without one (a kept folder admits its profile's only: other
            # hosts hold copies of it).
            self.identities.append(keys.CONSOLE)
        #: The router's addresses on tls/ endpoints: the certificate made for it names them.
        self.tls_hosts = [_host(e) for e in profile.router.listen if e.startswith("tls/")]
        self._made_access = False
        self._made_state = False
        self._reset_count = 0
        self._resets: Tally | None = None

    def heartbeat_file(self, name: str) -> Path:
        return self.state_dir / f"{name}.heartbeat"

    def env(self, name: str, extra: dict[str, str], identity: str | None) -> dict[str, str]:
        """A child's environment: ours, the profile's additions, where the router is and
        (a service) the file of its own credentials, never another's."""
        env = dict(os.environ)
        env.pop(CREDENTIALS_ENV, None)
        env.pop(TLS_ROOT_CA_ENV, None)
        env.update({key: expand(value, self._values) for key, value in extra.items()})
        # Unbuffered: a child's lines reach the prefixer as they are written.
        env.update(PYTHONUNBUFFERED="1", EAOG_CONNECT=self.endpoint, EAOG_SERVICE=name)
        env[heartbeat.HEARTBEAT_ENV] = str(self.heartbeat_file(name))
        if identity is not None:
            env[CREDENTIALS_ENV] = str(self.folder.credentials(identity))
            env[STATE_DIR_ENV] = str(self.state_dir)
            if self.endpoint.startswith("tls/"):
                env[TLS_ROOT_CA_ENV] = str(self.folder.ca)
        return env

    def client_config(self, identity: str = keys.OPERATOR, **settings: Any) -> TransportConfig:
        """A session config for ``identity`` on this stack (its credentials and, over TLS,
        the stack's CA)."""
        return joining(TransportConfig(connect=(self.endpoint,), **settings), self.folder,
                       identity)

    def credentials(self, identity: str = keys.OPERATOR) -> Path:
        """The file of an identity's credentials for this stack."""
        return self.folder.credentials(identity)

    def prepare_state(self) -> None:
        """An empty state folder: a new stack starts from its scene, never from what a
        stack killed earlier on this endpoint left."""
        shutil.rmtree(self.state_dir, ignore_errors=True)
        self.state_dir.mkdir(mode=0o700, parents=True)
        self._made_state = True
        # Where `eaog reset` finds whom to ask, and sees its reset done.
        (self.state_dir / SUPERVISOR_PID).write_text(f"{os.getpid()}\n", encoding="utf-8")
        self._resets = Tally(self.state_dir / RESETS)

    def prepare_access(self, say: Say) -> None:
        """New credentials and ACL for a stack whose router is ours; an external router's
        folder must hold ours already."""
        try:
            if self._router_ours and not self._folder_kept:
                AccessFolder.create(self.folder.path, self.identities, self.tls_hosts,
                                    self.links)
                self._made_access = True
                say(f"credentials of {len(self.identities) + len(self.links)} identities in "
                    f"{self.folder.path} (operator: {self.credentials()})")
            elif self._router_ours:  # named in the profile: kept for other hosts
                _, made = AccessFolder.kept(self.folder.path, self.identities, self.tls_hosts,
                                            self.links)
                say(f"{'made' if made else 'kept'} the access folder {self.folder.path} "
                    f"(operator: {self.credentials()})")
            else:
                for identity in self.identities:
                    read_credentials(self.folder.credentials(identity))
                if self.endpoint.startswith("tls/") and not self.folder.ca.is_file():
                    raise AccessError(f"no {self.folder.ca}: the router host's access folder "
                                      "holds the stack's CA; copy the folder whole")
        except (OSError, AccessError) as exc:
            raise StackFailed(f"access folder {self.folder.path}: {exc}", [ROUTER]) from exc

    def clear_state(self, keep: tuple[str, ...]) -> None:
        """Remove the state folder's files but those whose names start with one of
        ``keep``."""
        for path in self.state_dir.iterdir():
            if not path.name.startswith(keep):
                path.unlink()

    def count_reset(self) -> None:
        """One reset more, in ``resets`` of the state folder (where `eaog reset` sees it)."""
        self._reset_count += 1
        if self._resets is not None:
            self._resets.write(self._reset_count)

    def remove(self) -> None:
        """What this run made: the access folder (its passwords were this run's only) and
        the state folder."""
        if self._made_access:  # the passwords were this run's only
            self.folder.remove()
        if self._resets is not None:
            self._resets.close()
            self._resets = None
        if self._made_state:
            shutil.rmtree(self.state_dir, ignore_errors=True)
