"""The threads that share an estimate's stages (pipeline.estimate.workers)."""

import threading
import time

import pytest

from rgb2cad.pipeline.estimate.workers import Workers


def test_map_keeps_the_order_and_shares_slow_items_among_the_threads():
    workers = Workers(2)
    ran_in = set()

    def slow(x):
        ran_in.add(threading.get_ident())
        time.sleep(0.02)  # (sleep frees the interpreter's lock, as the compiled searches do)
        return x * x

    assert workers.map(slow, range(8)) == [x * x for x in range(8)]
    assert threading.get_ident() in ran_in and len(ran_in) == 2  # the caller and a helper
    assert workers.map(slow, []) == []
    assert Workers(1).map(slow, [3]) == [9]
    workers.close()


def test_map_from_within_an_item_or_a_background_task_does_not_wait_for_a_busy_helper():
    workers = Workers(2)
    release = threading.Event()
    # The only helper is held by a background map's item until the main map is done: the
    # nested maps meanwhile do their items themselves.
    def outer(x):
        if x == 0:
            release.wait(5.0)
            return -1
        return sum(workers.map(lambda y: y + x, range(4)))

    background = workers.background(lambda: workers.map(outer, range(2)))
    time.sleep(0.05)
    found = []
    # In a thread of its own, so that a map that waited for its queued helper (which only the
    # busy helper thread could run) fails this test instead of hanging it.
    main = threading.Thread(target=lambda: found.append(workers.map(
        lambda x: sum(workers.map(lambda y: x * y, range(3))), range(3))), daemon=True)
    main.start()
    main.join(2.0)
    assert found == [[0, 3, 6]]
    release.set()
    assert background.result(timeout=5.0) == [-1, 10]
    workers.close()


def test_an_error_in_an_item_is_raised_by_map():
    workers = Workers(2)

    def failing(x):
        if x == 5:
            raise ValueError("item 5")
        return x

    with pytest.raises(ValueError, match="item 5"):
        workers.map(failing, range(10))
    assert workers.map(failing, range(3)) == [0, 1, 2]  # the threads go on working
    workers.close()


def test_work_in_background_runs_beside_the_caller_only_with_threads_to_spare():
    caller = threading.get_ident()
    ran_in, release = [], threading.Event()

    def work():
        ran_in.append(threading.get_ident())
        release.wait(5.0)  # with 2 threads the caller goes on meanwhile
        return 42

    later = Workers(2).background(work)
    release.set()
    assert later.result(timeout=5.0) == 42 and ran_in[0] != caller
    release.clear()
    now = Workers(1).background(lambda: (ran_in.append(threading.get_ident()), 7)[1])
    assert now.done() and now.result() == 7 and ran_in[-1] == caller


def test_a_forked_child_starts_threads_of_its_own():
    import multiprocessing

    workers = Workers(2)
    assert workers.background(lambda: 1).result(timeout=5.0) == 1  # the parent's pools run
    assert workers.map(lambda x: x + 1, range(4)) == [1, 2, 3, 4]

    def child(queue):
        queue.put((workers.background(lambda: 2).result(timeout=5.0),
                   workers.map(lambda x: x * 2, range(4))))

    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    process = context.Process(target=child, args=(queue,))
    process.start()
    assert queue.get(timeout=20.0) == (2, [0, 2, 4, 6])
    process.join(10.0)
    workers.close()
