"""InputPoller: polls at its period until stopped, survives a failing poll, and a stop ends
it at once (the node destroys the subscriptions right after)."""

import threading
import time

import pytest

from physgen_ros.nodes.input_polling import InputPoller


def test_polls_at_its_period_until_stopped():
    times: list[float] = []
    poller = InputPoller(lambda: times.append(time.monotonic()), 0.02, pytest.fail)
    t0 = time.monotonic()
    poller.start()
    time.sleep(0.5)
    poller.stop()
    n = len(times)
    time.sleep(0.1)
    assert len(times) == n  # nothing after stop()
    # 0.5 s at 50 Hz: about 25 polls (a loaded CI machine may lose some, never gain many:
    # a late poll does not make the next ones burst to catch up)
    assert 10 <= n <= 27
    assert times[0] - t0 >= 0.02 - 1e-3  # the first poll waits one period


def test_a_failing_poll_is_reported_and_polling_goes_on():
    calls, errors = [], []

    def poll():
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("a bug")

    poller = InputPoller(poll, 0.01, errors.append)
    poller.start()
    deadline = time.monotonic() + 5.0
    while len(calls) < 5 and time.monotonic() < deadline:
        time.sleep(0.01)
    poller.stop()
    assert len(calls) >= 5
    assert len(errors) == 1 and isinstance(errors[0], RuntimeError)


def test_stop_waits_for_the_poll_in_flight_and_ends_a_long_wait_at_once():
    started, release = threading.Event(), threading.Event()
    finished: list[bool] = []

    def slow_poll():
        started.set()
        release.wait(5.0)
        finished.append(True)

    poller = InputPoller(slow_poll, 0.01, pytest.fail)
    poller.start()
    assert started.wait(5.0)
    threading.Timer(0.1, release.set).start()
    poller.stop()
    assert finished == [True]  # stop() returned after the poll ended, not during it

    idle = InputPoller(pytest.fail, 3600.0, pytest.fail)  # an hour to its first poll
    idle.start()
    t0 = time.monotonic()
    idle.stop()
    assert time.monotonic() - t0 < 1.0


def test_the_period_must_be_positive():
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="period"):
            InputPoller(lambda: None, bad, pytest.fail)
