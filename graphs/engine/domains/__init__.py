"""State models of staged tasks: what a graph file's ``[task] domain`` may name.

A staged task makes one augmented graph per stage (a Hanoi move); its domain says which
stages the current state allows, cheapest first, what state a completed stage leads to, the
stage that undoes a failed stage's partial work (a disk lifted and then stuck in hand), and
what the state is once perception saw objects off their places (``observe``): the stages
that mend them are recoveries, instantiated from the graph file's ``[[recovery]]``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol

from eaog.graphs.domains.hanoi import HanoiDomain


class Stage(Protocol):
    @property
    def binding(self) -> dict[str, str]: ...
    @property
    def key(self) -> Any: ...
    @property
    def cost_to_go(self) -> int: ...
    #: The category of object a recovery stage mends (its graph is the file's
    #: ``[[recovery]]`` hyper-arcs for it, bound by ``object`` and ``place``); None for a
    #: stage of the task's own template.
    @property
    def recovers(self) -> str | None: ...


class StagedDomain(Protocol):
    name: str

    def initial(self, params: Mapping[str, int]) -> Any: ...
    def goal_reached(self, state: Any) -> bool: ...
    def candidates(self, state: Any) -> Sequence[Stage]: ...
    def observe(self, state: Any, displaced: Mapping[str, str]) -> Any: ...
    def put_back(self, state: Any, binding: Mapping[str, str]) -> Stage | None: ...
    def advance(self, state: Any, stage: Any) -> Any: ...
    def describe(self, state: Any) -> str: ...
    def example_stages(self, params: Mapping[str, int]) -> Sequence[Stage]: ...
    def optimal_depth(self, params: Mapping[str, int]) -> int: ...
    def summarise(self, binding: Mapping[str, str], agents: list[str]) -> dict[str, object]: ...


DOMAINS: dict[str, StagedDomain] = {"hanoi": HanoiDomain()}
