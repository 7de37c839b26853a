"""Running many independent tasks — chases, sweep cells, simulated sequences — here, in a local
process pool, or on Ray.

:func:`run_tasks` takes the tasks and a *runner factory*: a picklable callable that builds, once
per worker, the callable that runs one task (so a worker loads the detector and builds the
worlds once, not per task). It yields each task's result **in task order**, whichever engine
ran it, so the rows a caller writes are the same, row for row and in the same order, for every
engine:

- ``jobs == 1`` and no Ray: one runner in this process;
- ``jobs > 1``: a :class:`~concurrent.futures.ProcessPoolExecutor` whose initializer builds each
  worker process's runner (:func:`_init_pool_worker`);
- ``ray=True`` (or an address): one Ray actor per job, each holding a runner; the factory goes
  through Ray's object store once. Without an address a local Ray instance starts with ``jobs``
  CPUs; ``"auto"`` joins the cluster this machine belongs to (``ray start``), and
  ``ray://host:10001`` a remote one. ``pip install -e ".[ray]"``.

A task that raises is run again, up to ``retries`` more times (on Ray, on any actor; an actor
that dies is replaced), and is then yielded as a :class:`TaskFailure` naming it and its last
error — never left out silently. A progress bar on stderr shows tasks done, running and
failed.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

DEFAULT_RETRIES = 1
"""Extra attempts a failed task gets before it is reported as failed."""


@dataclass(frozen=True)
class TaskFailure:
    """A task that failed on every attempt.

    Attributes:
        index: its position in the task list.
        task: ``repr`` of the task (shortened).
        error: its last error, one line (``Type: message``).
        attempts: how many times it ran.
    """

    index: int
    task: str
    error: str
    attempts: int

    def describe(self) -> str:
        """One line for a report."""
        return f"task {self.index} ({self.task}) failed {self.attempts}×: {self.error}"


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _short(task: Any, limit: int = 120) -> str:
    text = repr(task)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _attempt(runner: Callable[[Any], Any], task: Any) -> tuple[bool, Any]:
    """``(True, result)`` or ``(False, one-line error)``: errors travel as values, so every
    engine reports them alike (and a result never needs to pickle an exception)."""
    try:
        return True, runner(task)
    except Exception as exc:  # noqa: BLE001 - reported per task, never swallowed
        return False, _one_line(exc)


_POOL_RUNNER: Callable[[Any], Any] | None = None
"""The runner of a worker process of :func:`run_tasks`' pool, built once by the pool's
initializer (:func:`_init_pool_worker`); ``None`` in any other process."""


def _init_pool_worker(factory: Callable[[], Callable[[Any], Any]]) -> None:
    global _POOL_RUNNER
    _POOL_RUNNER = factory()


def _run_in_pool_worker(task: Any) -> tuple[bool, Any]:
    if _POOL_RUNNER is None:
        raise RuntimeError("not a run_tasks pool worker")
    return _attempt(_POOL_RUNNER, task)


def _check(tasks: Sequence[Any], jobs: int, retries: int) -> None:
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be an integer ≥ 1; got {jobs!r}")
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise ValueError(f"retries must be an integer ≥ 0; got {retries!r}")
    if not isinstance(tasks, Sequence):
        raise ValueError(f"tasks must be a sequence; got {type(tasks).__name__}")


class _Ordered:
    """Holds finished tasks until every earlier one has finished, then releases them."""

    def __init__(self) -> None:
        self.next = 0
        self.held: dict[int, Any] = {}

    def put(self, index: int, value: Any) -> Iterator[tuple[int, Any]]:
        self.held[index] = value
        while self.next in self.held:
            yield self.next, self.held.pop(self.next)
            self.next += 1


def _bar(total: int, desc: str, quiet: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="task", file=sys.stderr, disable=quiet,
                dynamic_ncols=True, mininterval=0.5, delay=0.5, leave=False)


def _status(bar, running: int, failed: int) -> None:
    bar.set_postfix_str(f"running {running}, failed {failed}", refresh=False)


def run_tasks(tasks: Sequence[Any], factory: Callable[[], Callable[[Any], Any]], *,
              jobs: int = 1, ray: bool | str = False, retries: int = DEFAULT_RETRIES,
              desc: str = "tasks", quiet: bool = False
              ) -> Iterator[tuple[int, Any | TaskFailure]]:
    """Runs ``factory()(task)`` for every task and yields ``(index, result)`` in task order.

    Args:
        tasks: the tasks (picklable for a pool or Ray).
        factory: builds one worker's runner (picklable: a top-level function or a
            :func:`functools.partial` of one); called once per worker.
        jobs: workers: processes of the pool, or Ray actors (≥ 1).
        ray: ``False`` for this process / the pool; ``True`` for a local Ray instance; a
            string for a Ray address (``"auto"``, ``"ray://host:10001"``).
        retries: extra attempts of a failed task (≥ 0).
        desc: the progress bar's label.
        quiet: no progress bar.

    Yields:
        ``(index, result)``, or ``(index, TaskFailure)`` for a task that failed every attempt,
        in the order of ``tasks``.

    Raises:
        ValueError: for ``jobs`` < 1, negative ``retries``, or Ray missing when asked for.
    """
    _check(tasks, jobs, retries)
    if not tasks:
        return
    if ray is not False and ray is not None:
        yield from _run_ray(tasks, factory, jobs, ray, retries, desc, quiet)
    elif jobs == 1 or len(tasks) == 1:
        yield from _run_here(tasks, factory, retries, desc, quiet)
    else:
        yield from _run_pool(tasks, factory, jobs, retries, desc, quiet)


def _failure_or_retry(index, task, error, attempts, retries):
    return TaskFailure(index, _short(task), error, attempts) if attempts > retries else None


def _run_here(tasks, factory, retries, desc, quiet):
    runner = factory()
    bar = _bar(len(tasks), desc, quiet)
    failed = 0
    try:
        for i, task in enumerate(tasks):
            for attempt in range(1, retries + 2):
                _status(bar, 1, failed)
                ok, value = _attempt(runner, task)
                if ok:
                    break
                fail = _failure_or_retry(i, task, value, attempt, retries)
                if fail is not None:
                    failed += 1
                    value = fail
                    break
            bar.update()
            yield i, value
    finally:
        bar.close()


def _run_pool(tasks, factory, jobs, retries, desc, quiet):
    order = _Ordered()
    bar = _bar(len(tasks), desc, quiet)
    attempts = [0] * len(tasks)
    failed = 0
    with ProcessPoolExecutor(max_workers=jobs, initializer=_init_pool_worker,
                             initargs=(factory,)) as pool:
        try:
            running = {}
            for i, task in enumerate(tasks):
                running[pool.submit(_run_in_pool_worker, task)] = i
                attempts[i] = 1
            while running:
                _status(bar, min(jobs, len(running)), failed)
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in done:
                    i = running.pop(fut)
                    try:
                        ok, value = fut.result()
                    except Exception as exc:  # noqa: BLE001 - a worker process died
                        ok, value = False, _one_line(exc)
                    if not ok:
                        fail = _failure_or_retry(i, tasks[i], value, attempts[i], retries)
                        if fail is None:
                            attempts[i] += 1
                            running[pool.submit(_run_in_pool_worker, tasks[i])] = i
                            continue
                        failed += 1
                        value = fail
                    bar.update()
                    yield from order.put(i, value)
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        finally:
            bar.close()


def _import_ray():
    try:
        import ray
    except ImportError:
        raise ValueError("Ray is not installed: pip install -e \".[ray]\"") from None
    return ray


@contextmanager
def ray_session(address: bool | str, cpus: int):
    """Ray, initialised for the block: a local instance with ``cpus`` CPUs (``address=True``)
    or the cluster at ``address``; an instance already initialised is used as it is (and not
    shut down).

    Yields:
        The ``ray`` module.

    Raises:
        ValueError: when Ray is not installed or cannot be started or reached.
    """
    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        kwargs = {"include_dashboard": False, "log_to_driver": False}
        if address is True:
            kwargs["num_cpus"] = cpus
        else:
            kwargs["address"] = str(address)
        try:
            ray.init(**kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            where = "a local instance" if address is True else address
            raise ValueError(f"cannot start or reach Ray ({where}): {_one_line(exc)}") from None
        started = True
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def _run_ray(tasks, factory, jobs, address, retries, desc, quiet):
    with ray_session(address, jobs) as ray:
        yield from _ray_loop(ray, tasks, factory, jobs, retries, desc, quiet)


class _RayWorker:
    """A Ray actor's state: its runner, built once from the factory."""

    def __init__(self, factory):
        self.runner = factory()

    def run(self, task):
        return _attempt(self.runner, task)


def _ray_loop(ray, tasks, factory, jobs, retries, desc, quiet):
    actor_cls = ray.remote(num_cpus=1, max_restarts=-1)(_RayWorker)
    factory_ref = ray.put(factory)
    actors = [actor_cls.remote(factory_ref) for _ in range(jobs)]
    order = _Ordered()
    bar = _bar(len(tasks), desc, quiet)
    attempts = [0] * len(tasks)
    failed = 0
    queue = list(range(len(tasks)))[::-1]
    busy: dict[Any, tuple[int, Any]] = {}
    idle = list(actors)
    try:
        while queue or busy:
            while idle and queue:
                i = queue.pop()
                actor = idle.pop()
                attempts[i] += 1
                busy[actor.run.remote(tasks[i])] = (i, actor)
            _status(bar, len(busy), failed)
            done, _ = ray.wait(list(busy), num_returns=1)
            for ref in done:
                i, actor = busy.pop(ref)
                idle.append(actor)  # an actor that died is restarted by Ray
                try:
                    ok, value = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - reported as the task's failure
                    ok, value = False, _one_line(exc)
                if not ok:
                    fail = _failure_or_retry(i, tasks[i], value, attempts[i], retries)
                    if fail is None:
                        queue.append(i)
                        continue
                    failed += 1
                    value = fail
                bar.update()
                yield from order.put(i, value)
    finally:
        bar.close()
        for actor in actors:
            ray.kill(actor)


def add_engine_arguments(parser, tasks: str) -> None:
    """``--jobs``, ``--ray [ADDRESS]`` and ``--retries`` of a command that runs ``tasks``
    (e.g. ``"chases"``) through :func:`run_tasks`."""
    parser.add_argument("--jobs", type=int, default=1,
                        help=f"{tasks} run at once: processes (1), or Ray actors with --ray")
    parser.add_argument("--ray", nargs="?", const=True, default=False, metavar="ADDRESS",
                        help=f"run the {tasks} on Ray: a local instance with --jobs CPUs, or "
                             "the cluster at ADDRESS ('auto', 'ray://host:10001'; the outputs "
                             "on storage every machine shares); pip install -e '.[ray]'")
    parser.add_argument("--retries", type=int, default=DEFAULT_RETRIES,
                        help=f"extra attempts of one of the {tasks} that failed, before it is "
                             f"reported ({DEFAULT_RETRIES})")


def failures_report(failures: Sequence[TaskFailure]) -> str:
    """The failed tasks, one line each (empty when none failed)."""
    return "\n".join(f.describe() for f in failures)


__all__ = ["DEFAULT_RETRIES", "TaskFailure", "add_engine_arguments", "failures_report",
           "ray_session", "run_tasks"]
