"""The threads that share an estimate's work: started once (an Estimator holds one Workers),
not at each of a photo's dozen parallel stages. Starting a pool of threads, handing it the
items and shutting it down again cost 0.5-1.6 ms of the interpreter's lock per stage, more
than some stages' work."""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor

import torch

from rgb2cad.pipeline.estimate.config import EstimateConfig


def search_threads(config: EstimateConfig) -> int:
    """The threads of the searches: SearchConfig.threads, 0 meaning torch's."""
    return config.search.threads or torch.get_num_threads()


def workers_for(config: EstimateConfig) -> Workers:
    """Workers of search_threads(config) threads."""
    return Workers(search_threads(config))


class Workers:
    """`threads` threads for an estimate's stages: the caller of map and threads - 1
    helpers, plus two threads for background work (the edge templates and scorers, made
    beside the PnPs). The pools start with the first work and end with the object."""

    def __init__(self, threads: int) -> None:
        self.threads = max(1, int(threads))
        self._helpers: ThreadPoolExecutor | None = None
        self._background: ThreadPoolExecutor | None = None
        self._pid = os.getpid()

    def _forked(self) -> None:
        """Forgets pools started before a fork: a child process inherits them without their
        threads, and their work would never run."""
        if self._pid != os.getpid():
            self._helpers = self._background = None
            self._pid = os.getpid()

    def map(self, function: Callable, items: Sequence) -> list:
        """[function(x) for x in items], in order, shared among the caller and the helpers:
        each takes the next item not yet taken, so that a slow item does not hold back the
        others. A call from within an item (or from background work) shares the helpers
        too, and never waits for a helper that has not begun: it does those items itself."""
        items = list(items)
        if self.threads <= 1 or len(items) <= 1:
            return [function(x) for x in items]
        self._forked()
        if self._helpers is None:
            self._helpers = ThreadPoolExecutor(self.threads - 1,
                                               thread_name_prefix="rgb2cad-worker")
        out = [None] * len(items)
        taken = itertools.count()  # next() is atomic under the interpreter's lock

        def work() -> None:
            for i in iter(taken.__next__, None):
                if i >= len(items):
                    return
                out[i] = function(items[i])

        helping = [self._helpers.submit(work)
                   for _ in range(min(self.threads - 1, len(items) - 1))]
        try:
            work()
        finally:
            for helper in helping:
                if not helper.cancel():
                    helper.result()  # a helper's error is raised here
        return out

    def background(self, function: Callable[[], object]) -> Future:
        """function() begun in a thread of its own where there are threads to spare
        (threads > 1), so that its result (Future.result()) is ready when asked after other
        work; computed at once otherwise. At most two run at a time (more wait their turn)."""
        if self.threads <= 1:
            done = Future()
            done.set_result(function())
            return done
        self._forked()
        if self._background is None:
            self._background = ThreadPoolExecutor(2, thread_name_prefix="rgb2cad-background")
        return self._background.submit(function)

    def close(self) -> None:
        """Ends the threads (they also end when the object is collected)."""
        for pool in (self._helpers, self._background):
            if pool is not None:
                pool.shutdown(wait=True)
        self._helpers = self._background = None
