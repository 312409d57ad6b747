"""Jobs spread over forked worker processes for the reproduction experiments."""

from __future__ import annotations

from dataclasses import dataclass

from threadpoolctl import threadpool_limits

__all__ = ["Pool", "Deferred", "Done"]


def _call(job):
    fn, args = job
    # one BLAS thread wherever a job runs: the thread count changes round-off, which
    # stick-slip friction amplifies (results are the same serial and in parallel)
    with threadpool_limits(limits=1):
        return fn(*args)


class Pool:
    """Jobs on forked worker processes (they inherit the warm caches), or in this
    process with ``workers=1`` (each run when its result is asked for, so that a
    progress bar over the results moves with them); results in submission order."""

    def __init__(self, workers: int) -> None:
        self.executor = None
        if workers > 1:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
            self.executor = ProcessPoolExecutor(
                workers, mp_context=multiprocessing.get_context(method))

    def submit(self, jobs: list) -> list:
        """Futures (``.result()``) of ``(function, args)`` jobs, in order."""
        if self.executor is None:
            return [Deferred(j) for j in jobs]
        return [self.executor.submit(_call, j) for j in jobs]

    def close(self) -> None:
        """Stop the workers; jobs not yet started are cancelled."""
        if self.executor is not None:
            self.executor.shutdown(cancel_futures=True)


class Deferred:
    """A job run in this process at the first ``.result()``; as a future's, a later
    call returns the same value or raises the same exception."""

    def __init__(self, job) -> None:
        self._job, self._value, self._error = job, None, None

    def result(self):
        if self._job is not None:
            job, self._job = self._job, None
            try:
                self._value = _call(job)
            except BaseException as err:  # an interrupt too: not a result of None later
                self._error = err
        if self._error is not None:
            raise self._error
        return self._value


@dataclass
class Done:
    """A result that is there already, with a future's ``.result()``."""

    value: object

    def result(self):
        return self.value
