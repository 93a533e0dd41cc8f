"""The project's one distributed engine: a local Dask cluster (``ecu analyze --samples``,
``hil fleet``) and how many worker processes it may have.

dask and distributed are the ``fleet`` extra: they are imported when a cluster is made
(:func:`distributed_api`), and a missing one is one line naming the extra.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import signal
import tempfile
from collections.abc import Iterator
from multiprocessing import resource_tracker
from typing import Any, Final

from ecu.errors import ConfigError
from ecu.extras import require
from ecu.interrupt import signals_deferred

_FLEET = "a Dask cluster (hil fleet, ecu analyze --samples)"

MAX_WORKERS_CAP = 64
"""Most worker processes of a local cluster on any machine (see :func:`max_workers`)."""


def max_workers() -> int:
    """Most worker processes of a local Dask cluster: 4 per CPU this process may use, at
    most :data:`MAX_WORKERS_CAP` (each is a Python process of a few hundred MB)."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    return max(1, min(MAX_WORKERS_CAP, 4 * cpus))


def check_workers(n: int, what: str = "--workers") -> int:
    """``n`` worker processes, 0 … :func:`max_workers` (else a one-line ConfigError)."""
    limit = max_workers()
    if not 0 <= n <= limit:
        raise ConfigError(
            f"{what} {n}: expected 0 … {limit} worker processes (4 per CPU, at most "
            f"{MAX_WORKERS_CAP}); for more, start a cluster and give --scheduler"
        )
    return n


LOOPBACK: Final = "127.0.0.1"
"""Where a local cluster listens: nothing of it is reachable from another machine."""

_WORKER_BLOCKED: Final = (signal.SIGINT, signal.SIGHUP)
"""The terminal's signals: blocked in the workers (SIGTERM, which their nanny uses, is not)."""


def distributed_api() -> Any:
    """``dask.distributed``, untyped (its API is only partly annotated)."""
    return require("distributed", "fleet", _FLEET)


@contextlib.contextmanager
def quiet_distributed(level: int = logging.ERROR) -> Iterator[None]:
    """Keep ``distributed``'s log (a line per worker started or closed) off stderr, a while."""
    log = logging.getLogger("distributed")
    before = log.level
    log.setLevel(max(level, before))
    try:
        yield
    finally:
        log.setLevel(before)


@contextlib.contextmanager
def local_cluster(workers: int) -> Iterator[Any]:
    """A client of a ``LocalCluster`` of ``workers`` single-threaded processes on the
    loopback interface, in a scratch directory of its own; all closed and removed on exit.
    The workers never see the terminal's signals (a Ctrl-C is the command's); a stop signal
    at any moment, the start too, closes them within a second, distributed's log silenced.

    Raises
    ------
    ConfigError
        ``workers`` outside 1 … :func:`max_workers`.
    """
    if check_workers(workers) == 0:
        raise ConfigError("a local cluster needs at least 1 worker, got 0")
    dask = require("dask", "fleet", _FLEET)

    dist = distributed_api()
    scratch = tempfile.mkdtemp(prefix="ecu-dask-")
    settings = {"temporary-directory": scratch, "distributed.comm.timeouts.connect": "60s",
                "distributed.comm.timeouts.tcp": "60s"}  # fmt: skip
    cluster = client = None
    failed = True
    with quiet_distributed():
        try:
            with dask.config.set(settings):
                # The cluster's loop thread, and so each worker it starts, inherits this
                # thread's signal mask. (multiprocessing's resource tracker unblocks them
                # where it starts: here, not in the thread that starts a worker.)
                resource_tracker.ensure_running()
                old = signal.pthread_sigmask(signal.SIG_BLOCK, _WORKER_BLOCKED)
                try:
                    with signals_deferred():  # a cluster half made could not be closed
                        cluster = dist.LocalCluster(
                            n_workers=0, threads_per_worker=1, processes=True, host=LOOPBACK,
                            dashboard_address=f"{LOOPBACK}:0",  # its HTTP server too
                            silence_logs=logging.CRITICAL, local_directory=scratch,
                        )  # fmt: skip
                finally:
                    signal.pthread_sigmask(signal.SIG_SETMASK, old)
                client = dist.Client(cluster)
                cluster.scale(workers)
                client.wait_for_workers(workers, timeout=120)
                yield client
                failed = False
        finally:
            _close_cluster(client, cluster, quiet=failed)
            shutil.rmtree(scratch, ignore_errors=True)


def _close_cluster(client: Any, cluster: Any, *, quiet: bool) -> None:
    """Close ``client`` and ``cluster`` (either may be None), the stop signals held off; after
    a failure or a signal (``quiet``) silently, the workers killed first (:func:`_halt`)."""
    with signals_deferred():
        if client is not None:
            with contextlib.suppress(Exception):
                client.close(timeout=5)
        if cluster is not None:
            if quiet:  # the teardown's complaints (distributed sets levels of its own)
                names = ["distributed", "tornado", "asyncio", *logging.root.manager.loggerDict]
                for name in names:
                    if name.split(".")[0] in ("distributed", "tornado", "asyncio"):
                        logging.getLogger(name).setLevel(logging.CRITICAL + 1)
                with contextlib.suppress(Exception):
                    cluster.sync(_halt, cluster, callback_timeout=10)
            with contextlib.suppress(Exception):
                cluster.close(timeout=20)


async def _halt(cluster: Any) -> None:
    """On the cluster's event loop: tell every nanny not to restart its worker, and kill the
    worker processes (those starting too: else the close would wait for their start)."""
    for nanny in list(cluster._created):  # (the workers' nannies: processes=True)
        nanny.close_gracefully("the command stopped")
        if nanny.pid:
            with contextlib.suppress(OSError):
                os.kill(nanny.pid, signal.SIGKILL)
