"""Run one function over many items, in this process or on Ray workers, results in input order.

:func:`map_ordered` is what batch evaluation (``python -m skills.evaluate_place
--workers N``) and batch builds share: with ``workers=1`` and no ``address``
it is a plain loop in this process; otherwise each item is a Ray task (one
CPU each, at most ``workers`` in flight) on a local Ray started with this
machine's cores, or on the cluster at ``address`` (``auto``: the cluster this
node belongs to, started with ``ray start``; or ``HOST:PORT`` of its head).
The results come back in the order of the items whatever order the tasks end
in, so a parallel run returns what the serial one does when ``fn`` depends on
its item alone.

Ray is optional (``pip install '.[scale]'``); without it only the serial path
runs, and asking for workers raises :class:`ParallelError` with the install
hint.  On a cluster every node needs this package installed (the same
version), since the workers import ``fn`` by its module.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Callable, Iterable
from types import ModuleType
from typing import Any, TypeVar

from tamp.errors import TampError

T = TypeVar("T")
R = TypeVar("R")

INSTALL_HINT = "pip install '.[scale]' (or pip install 'ray[tune]==2.61.*')"


class ParallelError(TampError):
    """Ray is missing, or the cluster cannot be reached; the message says what to do."""


def import_ray() -> ModuleType:
    """The ``ray`` module, or :class:`ParallelError` with the install hint."""
    try:
        import ray
    except ImportError:
        raise ParallelError(f"running on workers needs Ray, which is not installed: {INSTALL_HINT}") from None
    return ray


def init_ray(address: str | None = None) -> bool:
    """Connect this process to Ray; True when this call did it (the caller then shuts it down).

    ``address=None`` starts a local Ray with ``os.cpu_count()`` CPUs;
    ``"auto"`` or ``"HOST:PORT"`` connects to a running cluster.  Nothing
    happens (False) when this process is already connected.  Raises
    :class:`ParallelError` when Ray is missing or the cluster cannot be reached.
    """
    ray = import_ray()
    if ray.is_initialized():
        return False
    options: dict[str, Any] = {"logging_level": logging.WARNING, "configure_logging": True}
    try:
        if address is None:
            ray.init(num_cpus=os.cpu_count() or 1, include_dashboard=False, **options)
        else:
            ray.init(address=address, **options)
    except Exception as exc:  # Ray raises plain Exception too (a node that times out starting)
        ray.shutdown()  # stops what Ray knows it started (a node that failed to start may leave processes)
        where = "a local Ray" if address is None else f"the Ray cluster at {address!r}"
        hint = "" if address is None else " (start one with `ray start --head`, or check --address)"
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ParallelError(f"could not connect to {where}: {first}{hint}") from None
    return True


def _call(fn: Callable[[Any], Any], item: Any) -> Any:
    return fn(item)


def map_ordered(
    fn: Callable[[T], R],
    items: Iterable[T],
    *,
    workers: int = 1,
    address: str | None = None,
    desc: str | None = None,
) -> list[R]:
    """``[fn(x) for x in items]``, serially or spread over Ray workers, in the order of ``items``.

    Serial (in this process) for ``workers=1`` without ``address``; otherwise
    one Ray task per item with at most ``workers`` running at once, on a local
    Ray (started with this machine's cores and shut down afterwards) or on the
    cluster at ``address`` (see :func:`init_ray`).  ``fn`` and the items must
    pickle (a module-level function or a ``functools.partial`` of one).
    ``desc``: show a progress bar with this label on stderr.
    An exception in ``fn`` is raised here as it was raised there (the
    remaining tasks are cancelled).  Raises ValueError for ``workers < 1`` and
    :class:`ParallelError` as :func:`init_ray` does.
    """
    todo = list(items)
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    bar: Any = None
    if desc is not None:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc=desc, unit="item", file=sys.stderr)
    try:
        if workers == 1 and address is None:
            out = []
            for x in todo:
                out.append(fn(x))
                if bar is not None:
                    bar.update(1)
            return out
        return _map_ray(fn, todo, workers=workers, address=address, bar=bar)
    finally:
        if bar is not None:
            bar.close()


def _map_ray(fn: Callable[[T], R], todo: list[T], *, workers: int, address: str | None, bar: Any) -> list[R]:
    ray = import_ray()
    started = init_ray(address)
    try:
        task = ray.remote(num_cpus=1)(_call)
        fn_ref = ray.put(fn)  # shipped once, not with every task
        results: list[Any] = [None] * len(todo)
        pending: dict[Any, int] = {}
        nxt = 0
        try:
            while nxt < len(todo) or pending:
                while nxt < len(todo) and len(pending) < workers:
                    pending[task.remote(fn_ref, todo[nxt])] = nxt
                    nxt += 1
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    results[pending.pop(ref)] = ray.get(ref)
                    if bar is not None:
                        bar.update(1)
        except ray.exceptions.RayTaskError as exc:
            for ref in pending:
                ray.cancel(ref)
            cause = exc.cause
            if isinstance(cause, Exception):
                raise cause from None
            raise
        return results
    finally:
        if started:
            ray.shutdown()
