"""``eaog bench rpc``: request/reply round trips through a real router on loopback."""

from __future__ import annotations

import contextlib
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from eaog.deploy.bench import pictures, write_results


def request_reply(calls: int, delays_s: list[float], out: Path) -> int:
    """``eaog bench rpc``: request/reply round trips through a real router on loopback (KbQuery
    -> KbSnapshot, the smallest call of the loop): direct through a router as the stack runs
    it (authentication and ACL on), direct through an open router (the cost of security, as
    a ratio measured in the same run), and through the delay proxy. Writes
    ``rpc.{json,md,png}`` to ``out``."""
    import tempfile

    from eaog.deploy.delay_proxy import DelayProxy
    from eaog.protocol import keys
    from eaog.services.transport.access import AccessFolder

    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as folder:
        access = AccessFolder.create(Path(folder) / "access",
                                     ["knowledge_base", keys.OPERATOR])
        secured = ["--users", str(access.users), "--acl", str(access.acl)]
        with _router(secured) as port, _kb_server(port, access) as _:
            rows.append(_round_trips("direct, authenticated + ACL", port, calls, access))
            for delay in delays_s:
                with DelayProxy(("127.0.0.1", 0), ("127.0.0.1", port), delay_s=delay) as proxy:
                    rows.append(_round_trips(f"proxy {delay:g} s one-way", proxy.port,
                                             max(3, min(calls, 5)) if delay else calls,
                                             access))
        with _router([]) as port, _kb_server(port, None) as _:
            rows.append(_round_trips("direct, open router", port, calls, None))
    open_ms = rows[-1]["median_ms"]
    for row in rows:
        row["vs_open"] = row["median_ms"] / open_ms
    table = ["| link | calls | median [ms] | min [ms] | max [ms] | median / open |",
             "|---|---|---|---|---|---|"]
    table += [f"| {r['link']} | {r['calls']} | {r['median_ms']:.2f} | {r['min_ms']:.2f} | "
              f"{r['max_ms']:.2f} | {r['vs_open']:.2f} |" for r in rows]
    command = f"eaog bench rpc --calls {calls} --delays {' '.join(f'{d:g}' for d in delays_s)}"
    write_results(
        out, "rpc", rows, f"`{command}`, {pictures.machine()}: KbQuery -> KbSnapshot round "
        "trips (Node.call "
        "to Node.serve, two sessions in this one process) through a real router on "
        "loopback: as the stack runs it (user/password authentication and the ACL made "
        "from the key table), through the delay proxy adding a one-way delay each way "
        "(fewer calls when delayed), and through an open router; ratios to the open "
        "router's median, from the same run.", table)
    _plot_rpc(out / "rpc.png", rows, command)
    print("\n".join(table))
    return 0


def _plot_rpc(path: Path, rows: list[dict[str, Any]], command: str) -> None:
    """Median round trip per link with its range, log scale (``eaog bench rpc``)."""
    plt = pictures.pyplot()
    if plt is None:
        return
    figure, axes = plt.subplots(figsize=(8.5, 4.2))
    medians = [r["median_ms"] for r in rows]
    low = [r["median_ms"] - r["min_ms"] for r in rows]
    high = [r["max_ms"] - r["median_ms"] for r in rows]
    axes.bar(range(len(rows)), medians, yerr=[low, high], capsize=4, color="tab:blue")
    for x, median in enumerate(medians):
        axes.annotate(f"{median:.2f} ms", (x, median), textcoords="offset points",
                      xytext=(8, 2), fontsize="x-small")
    axes.set_yscale("log")
    axes.set_xticks(range(len(rows)), [r["link"].replace(", ", ",\n") for r in rows],
                    fontsize="x-small")
    axes.set_ylabel("round trip [ms] (median; bar: min to max)")
    axes.set_title(f"Request/reply on loopback through the router\n`{command}`",
                   fontsize="small")
    axes.grid(axis="y", which="both", alpha=0.3)
    pictures.save(plt, figure, path)


@contextlib.contextmanager
def _router(args: list[str]) -> Iterator[int]:
    """A router process on a free loopback port with ``args``; yields the port."""
    from eaog.deploy.profile import free_loopback_port

    port = free_loopback_port()
    router = subprocess.Popen([sys.executable, "-m", "eaog.services.transport.router",
                               "--listen", f"tcp/127.0.0.1:{port}", *args],
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert router.stdout is not None
        if not router.stdout.readline().startswith("eaog router ready"):
            raise RuntimeError("the router did not start")
        yield port
    finally:
        router.terminate()
        router.wait(10)


def _config(port: int, access: Any, identity: str) -> Any:
    from eaog.services.transport import TransportConfig

    return TransportConfig(connect=(f"tcp/127.0.0.1:{port}",), credentials=None
                           if access is None else str(access.credentials(identity)))


@contextlib.contextmanager
def _kb_server(port: int, access: Any) -> Iterator[Any]:
    """A session serving KB queries as the knowledge base does (its identity)."""
    from eaog.protocol import keys
    from eaog.protocol.messages import KbQuery, KbSnapshot, Stamp
    from eaog.services.transport import Node

    with Node(_config(port, access, "knowledge_base"), name="knowledge_base") as server:
        def answer(query: KbQuery) -> KbSnapshot:
            return KbSnapshot(revision=query.min_revision, stamp=Stamp(0))

        server.serve(keys.KB_QUERY, answer)
        server.declare_alive("knowledge_base")
        yield server


def _round_trips(label: str, port: int, calls: int, access: Any) -> dict[str, Any]:
    from eaog.protocol import keys
    from eaog.protocol.keys import CallPolicy
    from eaog.protocol.messages import KbQuery
    from eaog.services.transport import Node

    with Node(_config(port, access, keys.OPERATOR), name="bench-client") as client:
        client.wait_for(["knowledge_base"], 60)
        times = []
        for i in range(calls):
            began = time.perf_counter()
            client.call(keys.KB_QUERY, KbQuery(request_id=f"{label}-{i}"),
                        policy=CallPolicy(deadline_s=30))
            times.append(time.perf_counter() - began)
    return {"link": label, "calls": calls, "median_ms": 1e3 * statistics.median(times),
            "min_ms": 1e3 * min(times), "max_ms": 1e3 * max(times)}


