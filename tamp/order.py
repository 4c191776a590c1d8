"""A construction order: a topological order of the graph whose every prefix is stable.

The search is depth-first over topological orders, trying the ready steps in
spec order, so the first order tried is the spec's own order wherever the
graph allows it.  Each new prefix is checked with
:func:`tamp.stability.check_stable`.  Stability depends only on which blocks
are placed, not on the order they came in, so within one search a set's
result is computed once and a set from which no completion exists is never
explored twice.  Nothing is kept between calls.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import networkx as nx

from tamp.errors import OrderError, SpecError
from tamp.graph import AddBlock, compile_graph
from tamp.stability import StabilityResult, check_stable
from tamp.structure import Structure


class UnbuildableError(OrderError, SpecError):
    """No order keeps every intermediate structure stable.

    Both an ``OrderError`` (planning found no order) and a ``SpecError`` (the
    structure as specified cannot be built), so either ``except`` catches it.
    """


@dataclass(frozen=True)
class Failure:
    """A prefix that was stable, the step that could not follow it, and why."""

    prefix: tuple[str, ...]
    step: str
    result: StabilityResult


@dataclass(frozen=True)
class OrderResult:
    """A construction order and how it was found.

    ``checks``: the stability result of each prefix of ``order`` (the i-th
    after adding ``order[i]``).  ``n_checks``: settle simulations run in all.
    ``first_failure``: why the spec's own order (the first one tried) failed,
    when it did.
    """

    order: tuple[AddBlock, ...]
    checks: tuple[StabilityResult, ...]
    n_checks: int
    backtracks: int
    first_failure: Failure | None = None


def construction_order(
    structure: Structure, graph: nx.DiGraph | None = None, *, settle_s: float = 1.0
) -> list[AddBlock]:
    """The steps in an order that keeps every intermediate structure stable.

    ``graph`` defaults to :func:`tamp.graph.compile_graph` of the structure.
    Raises :class:`UnbuildableError` (an ``OrderError``) naming the longest
    stable prefix and why each next step fails when there is no such order.
    """
    return list(find_order(structure, graph, settle_s=settle_s).order)


def find_order(
    structure: Structure,
    graph: nx.DiGraph | None = None,
    *,
    settle_s: float = 1.0,
    max_checks: int | None = None,
) -> OrderResult:
    """Like :func:`construction_order`, with the stability results and search statistics.

    ``max_checks`` bounds the settle simulations (default ``max(200, 20 n)``
    for ``n`` blocks); past it the search gives up with an ``UnbuildableError``.
    """
    g = compile_graph(structure) if graph is None else graph
    steps = sorted(g.nodes, key=lambda s: s.index)
    n = len(steps)
    budget = max(200, 20 * n) if max_checks is None else max_checks
    preds = {s: frozenset(p.block_id for p in g.predecessors(s)) for s in steps}
    cache: dict[frozenset[str], StabilityResult] = {}
    dead: set[frozenset[str]] = set()
    failures: list[Failure] = []
    placed: list[AddBlock] = []

    def ready() -> Iterator[AddBlock]:
        done = {s.block_id for s in placed}
        return iter([s for s in steps if s.block_id not in done and preds[s] <= done])

    stack = [ready()]
    backtracks = 0
    while len(placed) < n:
        if not stack:
            raise UnbuildableError(_no_order_message(structure, failures, len(cache)))
        cand = next(stack[-1], None)
        if cand is None:
            dead.add(frozenset(s.block_id for s in placed))
            stack.pop()
            if placed:
                placed.pop()
                backtracks += 1
            continue
        ids = tuple(s.block_id for s in placed) + (cand.block_id,)
        key = frozenset(ids)
        if key in dead:
            continue
        if key not in cache:
            if len(cache) >= budget:
                raise UnbuildableError(_no_order_message(structure, failures, len(cache), gave_up=True))
            cache[key] = check_stable(structure, ids, settle_s=settle_s)
        result = cache[key]
        if not result.stable:
            failures.append(Failure(ids[:-1], cand.block_id, result))
            continue
        placed.append(cand)
        stack.append(ready())
    order = tuple(placed)
    checks = tuple(cache[frozenset(s.block_id for s in order[: i + 1])] for i in range(n))
    first = failures[0] if failures else None
    return OrderResult(order, checks, len(cache), backtracks, first)


def _no_order_message(structure: Structure, failures: list[Failure], n_checks: int, *, gave_up: bool = False) -> str:
    head = (
        f"{structure.source}: gave up looking for a stable construction order after {n_checks} stability checks"
        if gave_up
        else f"{structure.source}: no construction order keeps every intermediate structure stable"
    )
    if not failures:
        return head
    deepest = max(len(f.prefix) for f in failures)
    at = [f for f in failures if len(f.prefix) == deepest]
    prefix = at[0].prefix
    same = [f for f in at if set(f.prefix) == set(prefix)]
    tried = "; ".join(f"adding {f.step!r}: {f.result.describe()}" for f in same[:3])
    more = f" (and {len(same) - 3} more)" if len(same) > 3 else ""
    where = f"after [{', '.join(prefix)}]" if prefix else "with no block placed yet"
    return (
        f"{head} ({n_checks} checks); the longest stable prefix is {where} and no next block is stable: "
        f"{tried}{more}; support the block better or change the design"
    )
