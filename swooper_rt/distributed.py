"""Ray as the engine of training sweeps and Monte-Carlo evaluation (extra ``sweep``).

Two ways to reach a Ray:

- ``address`` None or ``"local"``: a private Ray instance on this machine, started for the
  call and shut down after it, with ``num_cpus`` CPUs (default: the machine's cores). It
  speaks on loopback only (Ray's own ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, the setting of
  its single-machine builds), without dashboard and without usage reporting.
- any other ``address`` (``auto``, ``HOST:PORT``, ``ray://HOST:10001``): an existing Ray
  cluster. Its nodes need the same swooper-rt installed, and the output folders of a
  sweep must be on a file system every node shares.

:func:`run_unordered` maps a picklable function over items as Ray tasks of one CPU each,
at most ``max_parallel`` at once, and yields each :class:`Outcome` as it finishes; a task
that raises or whose worker dies is an outcome with an ``error``, never an exception of
the caller.
"""

from __future__ import annotations

import importlib.util
import os
import socket
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from swooper_rt.config import ConfigError

LOCAL = "local"
_LOOPBACK_ONLY = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}
_OBJECT_STORE_BYTES = 200 * 1024 * 1024
"""A local instance's object store: tasks here return small records (a full default takes
30 % of the RAM)."""


def ray_available() -> bool:
    """Whether the ``ray`` package is installed (without importing it)."""
    return importlib.util.find_spec("ray") is not None


def _import_ray(flag: str) -> Any:
    if not ray_available():
        raise ConfigError(flag, "", "needs Ray: pip install 'swooper-rt[sweep]'")
    import ray

    return ray


def is_local(address: str | None) -> bool:
    return address is None or address == LOCAL


@contextmanager
def ray_session(
    address: str | None = None, num_cpus: int | None = None, flag: str = "--address"
) -> Iterator[Any]:
    """Connected to a Ray (see the module doc) for the ``with`` block; yields the ``ray``
    module. A connection made before (``ray.init`` by the caller) is used as it is and
    left open. ``flag`` names the option in the errors (exit 2): Ray missing, or no Ray
    at ``address``."""
    if is_local(address) and "ray" not in sys.modules:
        for key, value in _LOOPBACK_ONLY.items():
            os.environ.setdefault(key, value)
    ray = _import_ray(flag)
    if ray.is_initialized():
        yield ray
        return
    if not is_local(address):
        check_reachable(str(address), flag)
    try:
        if is_local(address):
            ray.init(
                address=LOCAL,
                num_cpus=num_cpus or os.cpu_count() or 1,
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
                object_store_memory=_OBJECT_STORE_BYTES,
            )
        else:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        where = "start a local Ray" if is_local(address) else f"connect to Ray at {address}"
        raise ConfigError(flag, "", f"cannot {where}: {exc}") from None
    try:
        yield ray
    finally:
        ray.shutdown()


CONNECT_TIMEOUT_S = 5.0
"""How long a cluster's address may take to accept a TCP connection (Ray's own connect
retries for about ten minutes)."""


def check_reachable(address: str, flag: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """A ``HOST:PORT`` or ``ray://HOST:PORT`` address must accept a TCP connection within
    ``timeout_s``; ConfigError otherwise. Other forms (``auto``) are left to Ray."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ConfigError(flag, "", f"no Ray at {address}: {exc.strerror or exc}") from None


@dataclass(frozen=True)
class Outcome:
    """What one task gave: ``value``, or ``error`` (non-empty) when it raised or died."""

    index: int
    value: Any = None
    error: str = ""


def run_unordered(
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    max_parallel: int | None = None,
    num_cpus: float = 1.0,
) -> Iterator[Outcome]:
    """``fn(item)`` for every item as Ray tasks (inside :func:`ray_session`), at most
    ``max_parallel`` submitted at once (None: all, the cluster's CPUs decide); outcomes in
    the order they finish. Tasks are not retried. Leaving the loop early (an exception,
    Ctrl-C) cancels what is still pending."""
    import ray

    task = ray.remote(num_cpus=num_cpus, max_retries=0)(fn)
    limit = len(items) if max_parallel is None else max(1, max_parallel)
    queue = list(enumerate(items))
    queue.reverse()
    pending: dict[Any, int] = {}
    try:
        while queue or pending:
            while queue and len(pending) < limit:
                i, item = queue.pop()
                pending[task.remote(item)] = i
            (done,), _ = ray.wait(list(pending), num_returns=1)
            i = pending.pop(done)
            try:
                yield Outcome(i, ray.get(done))
            except ray.exceptions.RayError as exc:
                yield Outcome(i, error=_error_text(exc))
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)


def _error_text(exc: BaseException) -> str:
    cause = getattr(exc, "cause", None)
    if isinstance(cause, BaseException):
        return f"{type(cause).__name__}: {cause}"
    first = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {first[0] if first else ''}"
