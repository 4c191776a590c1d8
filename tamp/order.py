"""A construction order: a topological order of the graph whose every prefix is stable.

The search is depth-first over topological orders, trying the ready steps in
spec order, so the first order tried is the spec's own order wherever the
graph allows it.  Each new prefix is checked with
:func:`tamp.stability.check_addition`: the previous prefix was stable, so
only the part of the structure the new block can affect is looked at (a
static-equilibrium test, and a settle simulation where that is not
conclusive), which keeps the time per block from growing with the size of
the structure.  Stability depends only on which blocks are placed, not on
the order they came in, so within one search a set's result is computed
once, a check of the same region (the same free and fixed blocks) reached
from another prefix is reused, and a set from which no completion exists is
never explored twice.  Nothing is kept between calls.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import networkx as nx

from tamp.errors import OrderError, SpecError
from tamp.graph import AddBlock, compile_graph
from tamp.stability import ContactModel, StabilityResult, check_addition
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
    after adding ``order[i]``).  ``n_checks``: stability checks run in all
    (each of one region of the structure), ``n_settles`` of them needed a
    settle simulation.  ``first_failure``: why the spec's own order (the
    first one tried) failed, when it did.
    """

    order: tuple[AddBlock, ...]
    checks: tuple[StabilityResult, ...]
    n_checks: int
    backtracks: int
    first_failure: Failure | None = None
    n_settles: int = 0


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
    progress: Callable[[int, int, int], None] | None = None,
) -> OrderResult:
    """Like :func:`construction_order`, with the stability results and search statistics.

    ``max_checks`` bounds the stability checks (default ``max(200, 20 n)``
    for ``n`` blocks); past it the search gives up with an ``UnbuildableError``.
    ``progress(placed, n, checks)`` is called after every check: the length
    of the stable prefix so far, the number of blocks, the checks run.
    """
    g = compile_graph(structure) if graph is None else graph
    steps = sorted(g.nodes, key=lambda s: s.index)
    n = len(steps)
    budget = max(200, 20 * n) if max_checks is None else max_checks
    preds = {s: frozenset(p.block_id for p in g.predecessors(s)) for s in steps}
    model = ContactModel(structure)
    cache: dict[frozenset[str], StabilityResult] = {}
    regional: dict[tuple[frozenset[str], frozenset[str]], StabilityResult] = {}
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
            raise UnbuildableError(_no_order_message(structure, failures, len(regional)))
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
            region = model.region(key, cand.block_id)
            if region not in regional:
                if len(regional) >= budget:
                    raise UnbuildableError(_no_order_message(structure, failures, len(regional), gave_up=True))
                regional[region] = check_addition(model, ids[:-1], cand.block_id, settle_s=settle_s)
                if progress is not None:
                    progress(len(placed), n, len(regional))
            cache[key] = _named(regional[region], ids)
        result = cache[key]
        if not result.stable:
            failures.append(Failure(ids[:-1], cand.block_id, result))
            continue
        placed.append(cand)
        stack.append(ready())
    order = tuple(placed)
    checks = tuple(cache[frozenset(s.block_id for s in order[: i + 1])] for i in range(n))
    first = failures[0] if failures else None
    settles = sum(1 for r in regional.values() if r.method == "settle")
    return OrderResult(order, checks, len(regional), backtracks, first, settles)


def _named(result: StabilityResult, ids: tuple[str, ...]) -> StabilityResult:
    """A region's result reused for the prefix ``ids`` (the same region reached another way)."""
    return result if result.block_ids == ids else dataclasses.replace(result, block_ids=ids)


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
