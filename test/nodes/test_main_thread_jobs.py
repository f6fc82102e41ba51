"""MainThreadJobs: jobs run on the serving thread, in order; errors reach the submitter; a
shutdown cancels what has not started, so no submitter waits for ever."""

import threading
import time

import pytest

from physgen_ros.nodes.main_thread_jobs import MainThreadJobs


def test_jobs_run_on_the_serving_thread_in_order():
    jobs = MainThreadJobs(poll_s=0.01)
    ran: list[tuple[int, int]] = []
    futures = []

    def submitter():
        for i in range(5):
            futures.append(jobs.submit(lambda i=i: ran.append((i, threading.get_ident())) or i))

    t = threading.Thread(target=submitter)
    t.start()
    t.join()
    jobs.serve(stop=lambda: len(ran) == 5)
    assert [i for i, _ in ran] == list(range(5))
    assert {ident for _, ident in ran} == {threading.get_ident()}
    assert [f.result(timeout=10) for f in futures] == list(range(5))


def test_an_exception_reaches_the_submitter_and_serving_goes_on():
    jobs = MainThreadJobs(poll_s=0.01)
    bad = jobs.submit(lambda: 1 / 0)
    good = jobs.submit(lambda: "ok")
    jobs.serve(stop=good.done)
    with pytest.raises(ZeroDivisionError):
        bad.result(timeout=10)
    assert good.result(timeout=10) == "ok"


def test_shutdown_cancels_pending_jobs_and_wakes_serve():
    jobs = MainThreadJobs(poll_s=10.0)  # serve must wake on shutdown, not on its poll
    server = threading.Thread(target=jobs.serve, args=(lambda: False,))
    started = threading.Event()
    release = threading.Event()

    def slow():
        started.set()
        release.wait(5)
        return "finished"

    running = jobs.submit(slow)
    server.start()
    assert started.wait(5)
    pending = jobs.submit(lambda: "never")
    jobs.shutdown()
    release.set()
    server.join(timeout=5)
    assert not server.is_alive()
    assert running.result(timeout=10) == "finished"  # the running job completes
    assert pending.cancelled()
    assert jobs.submit(lambda: 1).cancelled()  # after shutdown: cancelled at once


def test_serve_returns_when_stop_turns_true():
    jobs = MainThreadJobs(poll_s=0.01)
    t0 = time.monotonic()
    deadline = t0 + 0.2
    jobs.serve(stop=lambda: time.monotonic() > deadline)
    assert 0.15 < time.monotonic() - t0 < 2.0


def test_a_sigint_while_a_result_is_handed_over_stops_serving_as_a_keyboard_interrupt():
    # SIGINT raises KeyboardInterrupt on the main thread wherever it is, also inside
    # set_result (its done-callbacks run there). The old serve() then called set_exception on
    # the finished Future: InvalidStateError, and the node's console script exited 1 (seen once
    # in CI) instead of shutting down cleanly.
    jobs = MainThreadJobs(poll_s=0.01)
    done = jobs.submit(lambda: "reconstructed")

    def sigint_now(_future):
        raise KeyboardInterrupt

    done.add_done_callback(sigint_now)
    with pytest.raises(KeyboardInterrupt):
        jobs.serve(stop=lambda: False)
    assert done.result(timeout=1) == "reconstructed"


def test_a_sigint_inside_a_job_reaches_its_submitter_and_stops_serving():
    jobs = MainThreadJobs(poll_s=0.01)

    def interrupted():
        raise KeyboardInterrupt

    job = jobs.submit(interrupted)
    later = jobs.submit(lambda: "never")
    with pytest.raises(KeyboardInterrupt):
        jobs.serve(stop=lambda: False)
    with pytest.raises(KeyboardInterrupt):
        job.result(timeout=1)
    jobs.shutdown()
    assert later.cancelled()


def test_call_runs_inline_on_the_serving_thread_and_is_queued_from_others():
    jobs = MainThreadJobs(poll_s=0.01)
    # before anyone serves, the creating thread counts as the serving one: inline, no deadlock
    assert jobs.call(threading.get_ident) == threading.get_ident()
    server = threading.Thread(target=jobs.serve, args=(lambda: False,))
    server.start()
    try:
        # from the creating thread, now that another serves: queued to the server
        assert jobs.call(threading.get_ident) == server.ident
        # from a job (on the server) calling again: inline, not queued behind itself
        assert jobs.call(lambda: jobs.call(threading.get_ident)) == server.ident
        with pytest.raises(ZeroDivisionError):
            jobs.call(lambda: 1 / 0)
    finally:
        jobs.shutdown()
        server.join(timeout=10)
    assert not server.is_alive()


def test_call_after_shutdown_raises_cancelled():
    from concurrent.futures import CancelledError

    jobs = MainThreadJobs(poll_s=0.01)
    other: list[BaseException] = []

    def caller():
        try:
            jobs.call(lambda: "never")
        except BaseException as exc:
            other.append(exc)

    jobs.shutdown()
    t = threading.Thread(target=caller)
    t.start()
    t.join(timeout=10)
    assert not t.is_alive() and isinstance(other[0], CancelledError)
