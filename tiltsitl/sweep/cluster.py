"""Chunks of a sweep on a dask.distributed cluster (``tiltsitl sweep --cluster``), an optional extra:
``pip install '.[cluster]'``.

    --cluster tcp://HOST:PORT   a running scheduler (``dask scheduler``) and its workers
    --cluster local:W           a LocalCluster of W single-threaded worker processes on 127.0.0.1

Before any chunk goes out, every worker is asked (by a function sent by value, so that it runs
where tiltsitl is missing too) which tiltsitl it has: its version and a hash of its source. A worker
without it, or with another, is named and nothing is sent. Each worker then loads the compiled core
once (``warm``), and the round trip of an empty task is timed: chunks are sized so that this
overhead stays under OVERHEAD_FRACTION of a chunk's flight. Chunks come back in any order; a worker
that dies (``kill -9``) loses only the chunks it held, which the scheduler runs again elsewhere.

This module knows nothing of what a chunk is: the sweep hands it the task and the chunks.
"""

from __future__ import annotations

import math
import statistics
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass

INSTALL_HINT = "pip install 'tiltsitl[cluster]' (from a checkout: pip install '.[cluster]')"
CONNECT_TIMEOUT_S = 5.0       # an unreachable scheduler is an error after this long
WORKER_WAIT_S = 20.0          # a scheduler without a worker is an error after this long
OVERHEAD_FRACTION = 0.02      # the per-task overhead is at most this share of a chunk's flight ...
CHUNKS_PER_THREAD = 4         # ... and every worker thread gets at least this many chunks (balance, loss)
OVERHEAD_PROBES = 5           # empty tasks timed for the overhead (the median counts)
LOCAL_HOST = "127.0.0.1"


class ClusterError(RuntimeError):
    """The cluster cannot take the sweep; the message says which part and what to do."""


@dataclass(frozen=True)
class Address:
    kind: str            # "local" or "tcp"
    workers: int = 0     # local
    url: str = ""        # tcp


def parse_address(spec: str) -> Address:
    """``local:W`` or ``tcp://HOST:PORT`` (ValueError otherwise, naming the forms)."""
    if spec.startswith("local:"):
        try:
            w = int(spec[len("local:"):])
        except ValueError:
            w = 0
        if w < 1:
            raise ValueError(f"--cluster {spec}: local:W needs a number of workers W >= 1")
        return Address("local", workers=w)
    if spec.startswith("tcp://") and spec.rpartition(":")[2].isdigit() and len(spec) > len("tcp://"):
        return Address("tcp", url=spec)
    raise ValueError(f"--cluster {spec}: expected tcp://HOST:PORT (a running dask scheduler) or local:W")


def _distributed():
    try:
        import distributed  # the optional extra: imported only when a cluster is asked for
    except ImportError:
        raise ClusterError(f"--cluster needs dask.distributed, which is not installed: {INSTALL_HINT}") from None
    return distributed


def source_probe():
    """A function that tells which tiltsitl the process running it has: {"version", "source"} (a
    hash of the package's .py and .toml files) or {"error"}. Made here, inside a function, so that
    the cluster pickles it by value: it must run on a worker that cannot import tiltsitl."""

    def probe() -> dict:
        import hashlib  # inside: the function travels by value and must carry its imports
        import importlib
        import pathlib

        try:
            pkg = importlib.import_module("tiltsitl")
        except ImportError as e:
            return {"error": f"tiltsitl is not installed there ({e})"}
        root = pathlib.Path(pkg.__file__).parent
        digest = hashlib.sha256()
        for path in sorted(p for p in root.rglob("*") if p.suffix in (".py", ".toml") and p.is_file()):
            digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
        return {"version": getattr(pkg, "__version__", "?"), "source": digest.hexdigest()[:16]}

    return probe


def check_workers(client) -> int:
    """Every worker's tiltsitl against this one's; returns the number of worker threads.
    Raises ClusterError naming each worker that differs."""
    mine = source_probe()()
    theirs = client.run(source_probe(), on_error="return")
    bad = []
    for worker, found in sorted(theirs.items()):
        if isinstance(found, BaseException):
            bad.append(f"{worker}: the probe failed ({type(found).__name__}: {found})")
        elif "error" in found:
            bad.append(f"{worker}: {found['error']}")
        elif found != mine:
            bad.append(f"{worker}: tiltsitl {found['version']} (source {found['source']}), "
                       f"not {mine['version']} (source {mine['source']}) as here")
    if bad:
        raise ClusterError("workers that cannot fly this sweep (install this tiltsitl on them: "
                           "pip install -e . in this checkout, or the same release):\n  " + "\n  ".join(bad))
    return sum(client.nthreads().values())


@contextmanager
def connect(spec: str):
    """A Client of the cluster ``spec`` with at least one worker, closed (and a local cluster shut
    down) on exit."""
    address = parse_address(spec)
    distributed = _distributed()
    cluster = None
    try:
        if address.kind == "local":
            cluster = distributed.LocalCluster(n_workers=address.workers, threads_per_worker=1, processes=True,
                                               host=LOCAL_HOST, dashboard_address=":0")
            client = distributed.Client(cluster)
        else:
            try:
                client = distributed.Client(address.url, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError) as e:
                raise ClusterError(f"no dask scheduler answers at {address.url} within {CONNECT_TIMEOUT_S:g} s "
                                   f"({type(e).__name__}); start one with `dask scheduler` and workers with "
                                   f"`dask worker {address.url}`") from None
        try:
            try:
                client.wait_for_workers(1, timeout=WORKER_WAIT_S)
            except (TimeoutError, OSError):
                raise ClusterError(f"the scheduler at {client.scheduler.address} has no worker "
                                   f"(waited {WORKER_WAIT_S:g} s)") from None
            yield client
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def _nothing() -> None:
    return None


def task_overhead_s(client) -> float:
    """Median round trip (s) of an empty task: what a chunk costs beyond its flight."""
    times = []
    for _ in range(OVERHEAD_PROBES):
        t0 = time.perf_counter()
        client.submit(_nothing, pure=False).result()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def chunk_size(overhead_s: float, vehicle_s: float, vehicles: int, threads: int, cap: int) -> int:
    """Vehicles per chunk: enough that ``overhead_s`` is at most OVERHEAD_FRACTION of the chunk's
    flight (``vehicle_s`` per vehicle), few enough that each of ``threads`` gets CHUNKS_PER_THREAD
    chunks, and at most ``cap`` (memory)."""
    need = math.ceil(overhead_s / (OVERHEAD_FRACTION * max(vehicle_s, 1e-12)))
    balance = math.ceil(vehicles / (max(threads, 1) * CHUNKS_PER_THREAD))
    return max(1, min(need, balance, cap))


def run(client, task, shared, chunks: list, on_done, on_lost) -> None:
    """Submit ``task(shared, chunk)`` for every chunk; ``on_done(result)`` as each one finishes (in any
    order), ``on_lost(chunk, error)`` for a chunk the cluster could not run (its worker died more
    often than the scheduler allows, say)."""
    distributed = _distributed()
    shared_f = client.scatter(shared, broadcast=True)
    token = uuid.uuid4().hex[:8]  # a resumed sweep's chunks are new tasks, not the old ones' results
    futures = {client.submit(task, shared_f, chunk, key=f"tiltsitl-chunk-{chunk.id}-{token}", pure=False): chunk
               for chunk in chunks}
    for fut in distributed.as_completed(futures):
        chunk = futures[fut]
        try:
            result = fut.result()
        except Exception as e:  # noqa: BLE001  the sweep goes on without this chunk and says so
            on_lost(chunk, e)
            continue
        finally:
            fut.release()
        on_done(result)
