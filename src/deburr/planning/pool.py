"""Run independent tasks on local processes or on Ray, results handed back one at a time.

Shared by the dataset generator (:mod:`deburr.planning.dataset`) and the robustness campaign
(:mod:`deburr.scenarios.campaign`). A task is ``fn(spec)`` with ``spec`` a plain dict (picklable) and
``fn`` a module-level function; the caller gives the task ids to run (``todo``, an iterator), a
function that builds each spec from its id, how many results it still needs (``need``, checked before
each submission, so a run stops submitting once it has enough) and a callback for each result.

``backend="local"``: a pool of ``workers`` spawned processes (in this process when ``workers == 1``).
``backend="ray"``: ``ray.init(num_cpus=workers)`` locally, or the cluster at ``address``; Ray is an
optional dependency (``pip install 'deburr[ray]'``), imported only here.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from deburr.models.errors import ConfigError

BACKENDS = ("local", "ray")


def run_tasks(fn: Callable[[dict], dict], todo: Iterator[int], make_spec: Callable[[int], dict], workers: int,
              need: Callable[[], int], on_result: Callable[[dict], None], backend: str = "local",
              address: str | None = None) -> None:
    if backend not in BACKENDS:
        raise ConfigError(f"backend must be one of {list(BACKENDS)}, got {backend!r}")
    if backend == "ray":
        _run_ray(fn, todo, make_spec, workers, need, on_result, address)
    else:
        _run_local(fn, todo, make_spec, workers, need, on_result)


def _run_local(fn, todo, make_spec, workers, need, on_result) -> None:
    if workers == 1:
        for tid in todo:
            if need() <= 0:
                return
            on_result(fn(make_spec(tid)))
        return
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        running: set = set()

        def finished():
            nonlocal running
            done, running = wait(running, return_when=FIRST_COMPLETED)
            return [f.result() for f in done]

        try:
            _schedule(todo, make_spec, workers, need, on_result, lambda spec: running.add(pool.submit(fn, spec)),
                      lambda: len(running), finished)
        except BaseException:
            # interrupted (Ctrl-C, or SIGINT to this process alone): the workers still running a task would finish it
            # and then wait on a pipe nobody reads, orphaned, for ever; they are stopped with the run
            for f in running:
                f.cancel()
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def _schedule(todo, make_spec, workers, need, on_result, submit, n_running, finished) -> None:
    """The scheduling loop of both backends: keep up to ``workers`` tasks running (and no more than ``need()``),
    hand each result to ``on_result`` as it comes (``finished()`` waits for at least one), stop when the ids run out
    and nothing is running."""
    exhausted = False
    while True:
        while not exhausted and n_running() < workers and n_running() < need():
            tid = next(todo, None)
            if tid is None:
                exhausted = True
                break
            submit(make_spec(tid))
        if not n_running():
            return
        for result in finished():
            on_result(result)


def import_ray():
    """The ray module, or a one-line ConfigError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise ConfigError("--backend ray needs the optional ray package: pip install 'deburr[ray]' "
                          "(or pip install 'ray==2.60.0')") from None
    return ray


def _run_ray(fn, todo, make_spec, workers, need, on_result, address) -> None:
    ray = import_ray()
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(fn)
        running: list = []

        def finished():
            nonlocal running
            done, running = ray.wait(running, num_returns=1)
            return [ray.get(ref) for ref in done]

        _schedule(todo, make_spec, workers, need, on_result, lambda spec: running.append(remote.remote(spec)),
                  lambda: len(running), finished)
    finally:
        if started:
            ray.shutdown()
