"""Stack profiles: the router, the services in start order, their variables — the one list
of the stack's services, read by the supervisor (one process each) and by the in-process
composition (one thread each).

A profile is a TOML file (``deploy/profiles/local.toml``); unknown fields are refused so a typo
fails loudly. Service commands are argv lists with ``{name}`` placeholders: ``{python}`` (the
interpreter), ``{connect}`` (the router endpoint, or the in-process network's), and the
profile's ``[variables]`` (``--set NAME=VALUE`` overrides them).
"""

from __future__ import annotations

import re
import socket
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Final

import msgspec

from eaog.protocol.messages import AgentKind
from eaog.services.transport.config import DEFAULT_ENDPOINT

if TYPE_CHECKING:
    from eaog.graphs.scene import SceneRobot
    from eaog.graphs.task import Task

ROUTER: Final = "router"
SUPERVISOR: Final = "supervisor"
DEFAULT_PROFILE: Final = Path(__file__).resolve().parent / "profiles" / "local.toml"

#: The longest one-way delay a service's link may be given (the sessions' settings hold
#: to about 7 s: see ``TransportConfig.open_timeout_ms``).
MAX_DELAY_S: Final = 5.0

#: A name is a key segment and an output prefix: no ``/``, wildcards or spaces.
_NAME: Final = re.compile(r"[A-Za-z0-9_-]+\Z")


def _positive(**values: float) -> None:
    for name, value in values.items():
        if value <= 0:
            raise ValueError(f"{name} must be positive, got {value}")


class RestartSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """When a crashed child is started again: after ``backoff_initial_s``, doubling up to
    ``backoff_max_s``, at most ``max_restarts`` times in a row (0: never restarted). A child
    that ran ``reset_after_s`` before crashing starts a fresh series."""

    max_restarts: int = 3
    backoff_initial_s: float = 0.5
    backoff_max_s: float = 10.0
    reset_after_s: float = 60.0

    def __post_init__(self) -> None:
        if self.max_restarts < 0:
            raise ValueError(f"max_restarts must be >= 0, got {self.max_restarts}")
        if self.backoff_initial_s < 0:
            raise ValueError(f"backoff_initial_s must be >= 0, got {self.backoff_initial_s}")
        if self.backoff_max_s < self.backoff_initial_s:
            raise ValueError("backoff_max_s must be >= backoff_initial_s")
        _positive(reset_after_s=self.reset_after_s)

    def delay_s(self, restarts_so_far: int) -> float:
        """Back-off before the next restart."""
        return float(min(self.backoff_initial_s * 2.0**restarts_so_far, self.backoff_max_s))


class RouterSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The Zenoh router (``python -m eaog.services.transport.router``), or with ``external``
    one this supervisor neither starts nor stops (it runs on another host)."""

    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    #: The endpoint clients use (``{connect}``); default the first ``listen`` endpoint. Must
    #: be set when the router listens on a wildcard address such as ``0.0.0.0``, and with
    #: ``external``.
    connect: str | None = None
    #: The router is someone else's (another host's supervisor): start none, connect to
    #: ``connect``, leave it running at shutdown. ``listen``, ``args``, ``restart`` and
    #: ``env`` are then unused.
    external: bool = False
    #: The access folder (credentials of every identity, the router's ACL; its CA and
    #: certificate with TLS). Default: one per router endpoint under
    #: ``$XDG_STATE_HOME/eaog/access``, where the operator's tools (``eaog run --connect``)
    #: find it, made anew at every start and removed at the stop. Named here: made at the
    #: first start and kept (other hosts hold copies); with ``external``, the copy.
    access: str | None = None
    #: Identities of processes this supervisor does not start but the router must admit:
    #: another host's services (``robot_{robot}``: one per robot of the task's scene,
    #: ``perception``), or a tool that plays a service.
    identities: tuple[str, ...] = ()
    #: Other hosts' routers that join this one: the identity each presents, and the names of
    #: the services behind it, admitted for what those may do together (``link_grants``).
    #: ``robots`` (a variable) leaving a robot's services to the robot's own host adds its
    #: ``link_ROBOT`` here.
    links: dict[str, tuple[str, ...]] = msgspec.field(default_factory=dict)
    #: Off: the router authenticates every session but filters nothing (a ground
    #: station's, whose clients are one trust domain and whose link to the robot's router
    #: is filtered there, by that router's access control).
    access_control: bool = True
    #: Extra router arguments, e.g. ``["--lease-ms", "40000"]``, placeholders expanded as in
    #: service commands (``["--link", "{link}"]``).
    args: tuple[str, ...] = ()
    restart: RestartSpec = msgspec.field(default_factory=RestartSpec)
    env: dict[str, str] = msgspec.field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.external:
            if not self.connect:
                raise ValueError("router.external needs router.connect: the endpoint of the "
                                 "router to use, e.g. tcp/ROUTER_HOST:7447")
            return
        if not self.listen:
            raise ValueError("router.listen needs at least one endpoint")
        if self.connect is None:
            host = self.listen[0].partition("/")[2].rsplit(":", 1)[0].strip("[]")
            if host in ("0.0.0.0", "::", ""):
                raise ValueError(f"router listens on {self.listen[0]}: set router.connect "
                                 "to the address clients should use")

    @property
    def endpoint(self) -> str:
        """Where the supervisor and the services connect."""
        return self.connect if self.connect is not None else self.listen[0]


class ServiceSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One service process. ``command`` is an argv list in which ``{python}`` becomes the
    supervisor's interpreter, ``{connect}`` the router endpoint and any other ``{name}`` a
    variable of the profile (also in ``env`` values)."""

    name: str
    command: tuple[str, ...]
    #: The liveliness token that says the service is ready; default its name.
    ready_token: str | None = None
    #: Overrides the profile's ``ready_timeout_s`` (slow starters: motion planners).
    ready_timeout_s: float | None = None
    restart: RestartSpec = msgspec.field(default_factory=RestartSpec)
    env: dict[str, str] = msgspec.field(default_factory=dict)
    #: Start the services after this one only once it is ready (the recorder: so that it
    #: records every message the others send, start-up included).
    ready_before_next: bool = False
    #: CPUs the process may run on (``sched_setaffinity``, set right after the launch,
    #: before the interpreter starts its threads); none: any. Processes that hand work to
    #: each other in turn run faster on one core than bouncing between two (measured:
    #: ``eaog bench stack``).
    cpus: tuple[int, ...] | None = None
    #: A template for one service per agent of the task's graph of these kinds (``arm``,
    #: ``base``, ``device``): ``{agent}`` in the name, the command and the token is the
    #: agent, and for a device ``{action}`` what its cycles do and ``{effect}`` what they
    #: make true (both from the graph).
    for_agents: tuple[AgentKind, ...] = ()
    #: A template for one service per robot of the task's scene (``[[robot]]``): ``{robot}``
    #: in the name, the command and the token is the robot's id (a service reads the
    #: robot's model from the task's scene). In a service for arm or base agents,
    #: ``{robot}`` is the agent's robot.
    for_robots: bool = False
    #: A slow link between this service and the router: the supervisor puts it behind a
    #: loopback delay proxy that holds every byte this long in each direction (seconds;
    #: ``eaog up --delay NAME=S`` sets it from the command line). 0: a direct link.
    delay_s: float = 0.0
    #: Nothing depends on it (the operator console): the stack's start does not wait for
    #: it, a crash past its restart limit is reported and never stops the stack, and a
    #: mission neither waits for it nor counts on it.
    optional: bool = False
    #: The variable that turns it off: the service runs unless ``{switch}`` is ``off``
    #: (``--set console=off``).
    switch: str | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.delay_s <= MAX_DELAY_S:
            raise ValueError(f"service {self.name!r}: delay_s must be between 0 and "
                             f"{MAX_DELAY_S:g} s, got {self.delay_s}")
        if self.for_agents and self.for_robots:
            raise ValueError(f"service {self.name!r}: for_agents or for_robots, not both (a "
                             "service for arm or base agents is per robot already)")
        for what, value in (("name", self.name), ("ready_token", self.token)):
            for many, field in ((self.for_agents, "agent"), (self.for_robots, "robot")):
                if many and "{" + field + "}" not in value:
                    raise ValueError(f"service {what} {value!r}: a service for {field}s needs "
                                     f"{{{field}}} in its name")
            value = value.replace("{agent}", "agent").replace("{robot}", "robot")
            if not _NAME.match(value):
                raise ValueError(f"service {what} {value!r}: use letters, digits, _ and -")
        if not self.command:
            raise ValueError(f"service {self.name!r} has an empty command")
        if self.cpus is not None and (not self.cpus or min(self.cpus) < 0):
            raise ValueError(f"service {self.name!r}: cpus must list CPU numbers >= 0")
        if self.ready_timeout_s is not None:
            _positive(ready_timeout_s=self.ready_timeout_s)

    @property
    def token(self) -> str:
        return self.ready_token if self.ready_token is not None else self.name


class ProfileSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A whole stack: the router, the services in start order, and the supervisor's timeouts.
    Unknown fields are refused so a typo in a profile fails loudly."""

    router: RouterSpec = msgspec.field(default_factory=RouterSpec)
    services: tuple[ServiceSpec, ...] = ()
    #: Defaults of the ``{name}`` placeholders of service commands (``--set NAME=VALUE``
    #: overrides them). ``{timestamp}`` is the supervisor's start time unless set here; a
    #: value may itself use placeholders (``record = "runs/{timestamp}.mcap"``).
    variables: dict[str, str] = msgspec.field(default_factory=dict)
    #: How long each child may take to declare its token (at start and after a restart).
    ready_timeout_s: float = 30.0
    #: Shutdown: SIGINT, then SIGTERM after this long, then SIGKILL after ``sigterm_timeout_s``.
    sigint_timeout_s: float = 10.0
    sigterm_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        _positive(ready_timeout_s=self.ready_timeout_s, sigint_timeout_s=self.sigint_timeout_s,
                  sigterm_timeout_s=self.sigterm_timeout_s)
        names: set[str] = {ROUTER, SUPERVISOR}
        tokens: set[str] = {ROUTER}
        for service in self.services:
            if service.name in names:
                raise ValueError(f"service name {service.name!r} is reserved or repeated")
            if service.token in tokens:
                raise ValueError(f"ready token {service.token!r} is used twice")
            names.add(service.name)
            tokens.add(service.token)


class ProfileError(ValueError):
    """A profile file that cannot be read or does not describe a valid stack."""


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


def on_port(profile: ProfileSpec, port: int | None) -> ProfileSpec:
    """``profile`` with its router on ``tcp/127.0.0.1:PORT`` (None: a free port), and its
    viewer's live WebSocket on a free port, so that two stacks on one machine do not
    collide."""
    endpoint = f"tcp/127.0.0.1:{port or free_loopback_port()}"
    router = msgspec.structs.replace(profile.router, listen=(endpoint,), connect=None)
    variables = dict(profile.variables)
    if "viewer_port" in variables:  # the live view too
        variables["viewer_port"] = str(free_loopback_port())
    return msgspec.structs.replace(profile, router=router, variables=variables)


def load_profile(path: str | Path) -> ProfileSpec:
    """Decode a TOML profile, naming the file in every error."""
    try:
        return msgspec.toml.decode(Path(path).read_bytes(), type=ProfileSpec)
    except (OSError, msgspec.DecodeError) as exc:
        raise ProfileError(f"{path}: {exc}") from exc


#: A placeholder in a service command: ``{name}``.
PLACEHOLDER: Final = re.compile(r"\{([A-Za-z_][A-Za-z0-9_]*)\}")


def _unknown(name: str, text: str) -> ProfileError:
    return ProfileError(f"unknown placeholder {{{name}}} in {text!r}: set it with "
                        f"--set {name}=VALUE or in the profile's [variables]")


def expand(text: str, values: Mapping[str, str]) -> str:
    """Every ``{name}`` of ``text`` replaced from ``values``; any other ``{name}`` is an
    error naming it (a typo must not reach a service as a literal argument)."""

    def replace(match: re.Match[str]) -> str:
        name = match.group(1)
        if name not in values:
            raise _unknown(name, text)
        return values[name]

    return PLACEHOLDER.sub(replace, text)


def _resolve(variables: Mapping[str, str], built_in: Mapping[str, str]) -> dict[str, str]:
    """The value of every placeholder: the built-ins, and each variable with the
    placeholders in its own value replaced (other variables or built-ins; no cycles)."""
    for name in built_in:
        if name in variables:
            raise ProfileError(f"{{{name}}} is built in and cannot be set as a variable")
    values = dict(built_in)
    resolving: list[str] = []

    def resolve(name: str) -> str:
        if name in values:
            return values[name]
        if name in resolving:
            cycle = " -> ".join(f"{{{n}}}" for n in [*resolving[resolving.index(name):], name])
            raise ProfileError(f"variables refer to each other in a cycle: {cycle}")
        text = variables[name]
        resolving.append(name)

        def replace(match: re.Match[str]) -> str:
            inner = match.group(1)
            if inner not in values and inner not in variables:
                raise _unknown(inner, text)
            return resolve(inner)

        values[name] = PLACEHOLDER.sub(replace, text)
        resolving.pop()
        return values[name]

    for name in variables:
        resolve(name)
    return values


def placeholder_values(profile: ProfileSpec, variables: Mapping[str, str] | None,
                       connect: str) -> dict[str, str]:
    """Every placeholder's value for ``profile``: its variables overridden by
    ``variables`` and resolved, ``{timestamp}`` (now, unless set), ``{python}`` and
    ``{connect}``."""
    merged = {"timestamp": time.strftime("%Y%m%d-%H%M%S"), **profile.variables,
              **(variables or {})}
    return _resolve(merged, {"python": sys.executable, "connect": connect})


#: The value of a service's ``switch`` variable that leaves it out.
OFF: Final = "off"


def switched(profile: ProfileSpec, values: Mapping[str, str]) -> ProfileSpec:
    """``profile`` without the services whose ``switch`` variable is ``off``."""
    for service in profile.services:
        if service.switch is not None and service.switch not in values:
            raise _unknown(service.switch, f"switch = {service.switch!r}")
    kept = tuple(s for s in profile.services
                 if s.switch is None or values[s.switch].strip().lower() != OFF)
    if len(kept) == len(profile.services):
        return profile
    return msgspec.structs.replace(profile, services=kept)


def for_task(profile: ProfileSpec, values: Mapping[str, str]) -> ProfileSpec:
    """``profile`` with each service for robots (``for_robots``) made one service per robot
    of the task ``{task}``'s scene with ``{params}`` (from ``values``), each service for
    agents (``for_agents``) one per agent of its graph, and ``{robot}`` in any other
    service's command the task's (first) robot; ProfileError when the task does not load.
    Services switched off (``switch``) are left out first. A profile without any of these
    is returned as it is."""
    profile = switched(profile, values)
    if not any(s.for_agents or s.for_robots
               or any("{robot}" in arg for arg in s.command)
               for s in profile.services) and \
            not any("{robot}" in i for i in profile.router.identities):
        return profile
    from eaog.graphs.task import load_task, parse_params

    try:
        task = load_task(values["task"], parse_params(values.get("params", "")),
                         values.get("scene") or None)
    except KeyError:
        raise ProfileError("services for agents need a {task} variable") from None
    except (OSError, ValueError) as exc:
        raise ProfileError(str(exc)) from exc
    here = robots_here(values, [r.id for r in task.scene.robots])
    services: list[ServiceSpec] = []
    away: dict[str, list[str]] = {}  # a robot's services left to its own host
    for service in profile.services:
        if service.for_robots:
            fills = [_robot_fill(robot) for robot in task.scene.robots]
        elif service.for_agents:
            fills = [_agent_fill(task, agent) for agent in task.agents_of(*service.for_agents)]
        else:
            fills = [_robot_fill(task.robot)]
        for fill in fills:
            one = _filled(service, fill)
            if here is not None and (service.for_robots or service.for_agents) and \
                    "robot" in fill and fill["robot"] not in here:
                away.setdefault(fill["robot"], []).append(one.token)
            else:
                services.append(one)
    identities = [i.replace("{robot}", robot.id) for i in profile.router.identities
                  for robot in (task.scene.robots if "{robot}" in i else task.scene.robots[:1])]
    links = dict(profile.router.links)
    if profile.router.access_control and not profile.router.external:
        links.update({link_identity(rid): tuple(tokens) for rid, tokens in away.items()})
    router = msgspec.structs.replace(profile.router, identities=tuple(identities), links=links)
    try:
        return msgspec.structs.replace(profile, router=router, services=tuple(services))
    except ValueError as exc:
        raise ProfileError(str(exc)) from exc


#: The variable naming the robots whose services a stack runs (``for_robots``, and the
#: ``for_agents`` of their arms and bases): ``all`` (unset), ``none``, or their ids, comma
#: separated. The others run on their own hosts, behind routers of their own.
ROBOTS: Final = "robots"


def robots_here(values: Mapping[str, str], scene_robots: Sequence[str]) -> set[str] | None:
    """The robots whose services run here (``robots``; None: all of the scene's)."""
    text = values.get(ROBOTS, "all").strip()
    if text in ("", "all"):
        return None
    ids = set() if text == "none" else {r.strip() for r in text.split(",") if r.strip()}
    unknown = sorted(ids - set(scene_robots))
    if unknown:
        raise ProfileError(f"robots={text}: the scene has no robot {', '.join(unknown)} (its "
                           f"robots: {', '.join(scene_robots)}; or all, or none)")
    return ids


def link_identity(robot: str) -> str:
    """The identity the router of ``robot``'s own host presents to the stack's router."""
    return f"link_{robot}"


def _robot_fill(robot: SceneRobot) -> dict[str, str]:
    """``{robot}`` of a scene's robot."""
    return {"robot": robot.id}


def _agent_fill(task: Task, agent: str) -> dict[str, str]:
    """The placeholders of ``agent``'s service: for a device its name, the verb it declares
    (``{action}``) and what its cycles make true (``{effect}``); for an arm or a base its
    robot's and the robot's own name of it (a graph's ``right_arm`` may be a TIAGo's
    ``arm``: its planner is ``motion_planner_tiago_arm``)."""
    spec = task.agents[agent]
    if spec.kind is AgentKind.DEVICE:
        return {"agent": agent, "action": spec.does or "", "effect": spec.effect or ""}
    return {"agent": task.robot_agent(agent), **_robot_fill(task.robot_of(agent))}


def _filled(service: ServiceSpec, fill: Mapping[str, str]) -> ServiceSpec:
    """One service of a template: each ``{name}`` of ``fill`` replaced."""

    def put(text: str) -> str:
        for name, value in fill.items():
            text = text.replace("{" + name + "}", value)
        return text

    return msgspec.structs.replace(
        service, name=put(service.name), command=tuple(map(put, service.command)),
        ready_token=None if service.ready_token is None else put(service.ready_token),
        for_agents=(), for_robots=False)


def expanded(profile: ProfileSpec, variables: Mapping[str, str] | None = None) -> ProfileSpec:
    """``profile``'s services as they run with ``variables`` (see :func:`for_task`)."""
    return for_task(profile, placeholder_values(profile, variables, profile.router.endpoint))


def with_delays(profile: ProfileSpec, delays: Mapping[str, float]) -> ProfileSpec:
    """``profile`` with these services' ``delay_s`` set (by service name, as expanded for
    the task); ProfileError for a name the profile has not, or a delay out of range."""
    names = {s.name for s in profile.services}
    unknown = sorted(set(delays) - names)
    if unknown:
        raise ProfileError(f"--delay: no service {', '.join(map(repr, unknown))} in the "
                           f"profile (its services: {', '.join(sorted(names))})")
    try:
        return msgspec.structs.replace(profile, services=tuple(
            msgspec.structs.replace(s, delay_s=delays[s.name]) if s.name in delays else s
            for s in profile.services))
    except ValueError as exc:
        raise ProfileError(f"--delay: {exc}") from exc


def service_commands(profile: ProfileSpec, values: Mapping[str, str]) -> list[list[str]]:
    """The argv of each service of ``profile``, in start order, placeholders expanded."""
    return [[expand(arg, values) for arg in s.command] for s in profile.services]
