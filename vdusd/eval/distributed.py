"""Bakes on a Dask cluster: the chunks of a value-clip bake as Dask tasks (issue 13 d).

``vdusd bake --workers N`` starts a local cluster (``distributed.LocalCluster``: N worker
processes, one thread each, single-threaded BLAS) for the run; ``--scheduler tcp://HOST:PORT``
uses a running one (``dask scheduler`` plus ``dask worker tcp://HOST:PORT`` processes on any
machines that see the shot and the output folder at the same paths; docs/dask.md).

The bake is planned once here (every check, the weights of every frame) and split into the
chunks of :func:`vdusd.eval.clips.prepare_chunks`; each chunk is one task
(:func:`vdusd.eval.clips.run_chunk`: the worker opens the stage and writes the chunk's clip
layer into the clip set's temporary folder). A task that raises is run again up to `retries`
times; a task whose worker dies (killed, out of memory) is given to another worker by the
scheduler, up to its ``distributed.scheduler.allowed-failures`` deaths (set to `retries` for a
local cluster). When every chunk is written, the clip set is checked and committed at once
(:meth:`vdusd.eval.clips.ChunkedBake.finish`); when a chunk fails for good nothing of the output
appears and an earlier output stays as it was. The clips are the bytes a serial ``--chunk``
bake writes.

Dask is an optional extra (``pip install "vdusd[dask]"``): this module imports it only when a
distributed bake runs, and nothing else in vdusd imports this module unless asked to.
"""

from __future__ import annotations

import logging
import math
import os
import uuid
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from pathlib import Path

from vdusd.errors import VdError
from vdusd.eval.bake import plan_bake, result_of
from vdusd.eval.clips import (
    ChunkedBakeResult,
    ChunkTask,
    choose_chunk,
    prepare_chunks,
    run_chunk,
)
from vdusd.progress import Progress

DEFAULT_RETRIES = 2
"""Times a chunk is run again after its task raised (and, on a local cluster, after its worker
died) before the bake fails."""
CONNECT_TIMEOUT = 10.0
"""Seconds to reach a scheduler (and to wait for its first worker) before giving up."""
INSTALL_HINT = 'pip install "vdusd[dask]"'


def _dask():
    """The ``distributed`` module, or VdError saying how to install it."""
    try:
        import distributed
    except ImportError:
        raise VdError(f"--workers / --scheduler need Dask, which is not installed "
                      f"({INSTALL_HINT})") from None
    return distributed


def check_workers(workers: object) -> int:
    """`workers` as a count of local worker processes: VdError unless a whole number >= 1."""
    if isinstance(workers, bool) or not isinstance(workers, int):
        raise VdError(f"--workers {workers!r} is not a whole number of worker processes")
    if workers < 1:
        raise VdError(f"--workers {workers} must be at least 1 worker process")
    return int(workers)


def connect(stack: ExitStack, *, workers: int | None = None, scheduler: str | None = None,
            timeout: float = CONNECT_TIMEOUT, retries: int = DEFAULT_RETRIES):
    """A ``distributed.Client`` closed with `stack`: on a new local cluster of `workers`
    processes (closed with it), or on the running scheduler at address `scheduler` (reached,
    with at least one worker, within `timeout` seconds; VdError naming the address
    otherwise). Returns (client, number of workers)."""
    distributed = _dask()
    import dask

    if (workers is None) == (scheduler is None):
        raise VdError("give either --workers N (a local Dask cluster) or --scheduler ADDRESS "
                      "(a running one)")
    quiet_logs = logging.ERROR
    for name in ("distributed", "tornado"):
        logging.getLogger(name).setLevel(quiet_logs)
    if workers is not None:
        n = check_workers(workers)
        with dask.config.set({"distributed.scheduler.allowed-failures": int(retries)}):
            try:
                cluster = stack.enter_context(distributed.LocalCluster(
                    n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                    silence_logs=quiet_logs, scheduler_port=0))
            except Exception as exc:
                raise VdError(f"could not start a local Dask cluster of {n} worker(s): "
                              f"{type(exc).__name__}: {exc}") from None
            client = stack.enter_context(distributed.Client(cluster, timeout=timeout))
        return client, n
    address = str(scheduler).strip()
    if not address:
        raise VdError("--scheduler needs an address (expected tcp://HOST:PORT)")
    try:
        client = stack.enter_context(distributed.Client(address, timeout=timeout))
    except (OSError, TimeoutError, ValueError) as exc:
        raise VdError(f"cannot reach the Dask scheduler at {address} within {timeout:g} s "
                      f"({type(exc).__name__}: {exc}); expected a running `dask scheduler`"
                      ) from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        raise VdError(f"the Dask scheduler at {address} has no worker after {timeout:g} s "
                      f"({type(exc).__name__}); start `dask worker {address}` processes"
                      ) from None
    return client, len(client.nthreads()) or 1


def _frames_of(task: ChunkTask) -> str:
    return f"{task.frames[0]:g}..{task.frames[-1]:g}" if task.frames else "none"


def bake_distributed(stage_path: str | os.PathLike[str], view_space: str, camera: str,
                     out: str | os.PathLike[str], *, workers: int | None = None,
                     scheduler: str | None = None, chunk: int | None = None,
                     frames: Sequence[float] | None = None, weights: bool = False,
                     mode: str = "points", retries: int = DEFAULT_RETRIES,
                     timeout: float = CONNECT_TIMEOUT, client=None,
                     runner: Callable[[ChunkTask], str] = run_chunk,
                     quiet: bool = True) -> ChunkedBakeResult:
    """Bake the view space at prim path `view_space` of the stage file `stage_path` along
    the camera prim path `camera` into the value-clip set `out`, one Dask task per chunk of
    `chunk` frames (default: the frames shared evenly by the workers, smaller when the memory
    budget asks for it), on a local cluster of `workers` processes, the scheduler at address
    `scheduler`, or an existing ``distributed.Client`` `client`. `runner` runs one
    :class:`~vdusd.eval.clips.ChunkTask` in a worker (default :func:`run_chunk`; a picklable
    callable). The set's provenance records ``workers`` (the number of Dask workers) and
    ``engine`` "dask". Returns what the clip set holds; VdError when a chunk failed for good
    (nothing of the output is left) or the cluster cannot be reached."""
    from vdusd.stage_io import open_stage

    if workers is not None:
        check_workers(workers)
    if not (isinstance(timeout, int | float) and math.isfinite(timeout) and timeout > 0):
        raise VdError(f"--connect-timeout {timeout!r} must be a positive number of seconds")
    if client is None and (workers is None) == (scheduler is None):
        raise VdError("give either --workers N (a local Dask cluster) or --scheduler ADDRESS "
                      "(a running one)")
    stage_path = Path(stage_path).absolute()  # workers may run in other folders
    stage = open_stage(stage_path)
    prim = stage.GetPrimAtPath(view_space)
    if not prim:
        raise VdError("no prim at the view space path (expected a VdViewSpace)",
                      file=str(stage_path), prim=view_space)
    kwargs = {} if mode == "points" else {"mode": mode}
    plan = plan_bake(prim, camera, out, frames=list(frames) if frames else None,
                     weights=weights, budget=False, **kwargs)
    by_budget = choose_chunk(plan, chunk)  # checks an explicit chunk; None: the bake fits
    with ExitStack() as stack:
        if client is None:
            client, _ = connect(stack, workers=workers, scheduler=scheduler, timeout=timeout,
                                retries=retries)
        threads = client.nthreads()  # worker address -> threads: the tasks that run at once
        count, slots = len(threads) or 1, sum(threads.values()) or 1
        size = by_budget if chunk is not None else min(
            by_budget or plan.frame_count, math.ceil(plan.frame_count / slots))
        job = prepare_chunks(None, None, None, None, size, plan=plan)
        try:
            _run(client, job.tasks, runner, retries, quiet, job.layout.root)
        except BaseException:
            job.discard()
            raise
        done = job.finish(workers=count, extra={"engine": "dask"})
    res = result_of(plan, done.path)
    result = ChunkedBakeResult(**res.__dict__, files=done.files, clips=done.clips,
                               chunk=job.chunk)
    result.warnings = list(dict.fromkeys(result.warnings + done.warnings))
    return result


def _run(client, tasks: list[ChunkTask], runner: Callable[[ChunkTask], str], retries: int,
         quiet: bool, out: Path) -> list[Path]:
    """Submit one task per chunk, wait for all; VdError naming the first chunk that failed
    for good (the others are cancelled)."""
    distributed = _dask()
    token = uuid.uuid4().hex[:8]
    futures = [client.submit(runner, task, key=f"vdusd-chunk-{task.index + 1}-{token}",
                             retries=int(retries), pure=False) for task in tasks]
    index = {f.key: k for k, f in enumerate(futures)}
    written: list[Path] = [Path(t.out) for t in tasks]
    try:
        with Progress(len(tasks), "bake chunks", quiet=quiet) as progress:
            for n, future in enumerate(distributed.as_completed(futures), start=1):
                k = index[future.key]
                try:
                    future.result()
                except Exception as exc:
                    task = tasks[k]
                    raise VdError(
                        f"chunk {k + 1}/{len(tasks)} (frames {_frames_of(task)}) failed on the "
                        f"Dask cluster after {retries} retries: {type(exc).__name__}: {exc}",
                        file=str(out)) from None
                progress.update(n)
    except BaseException:
        client.cancel(futures, force=True)
        raise
    return written


__all__ = ["CONNECT_TIMEOUT", "DEFAULT_RETRIES", "bake_distributed", "check_workers",
           "connect"]
