"""The reconstruction node runs every torch call on one thread, its jobs thread.

Why it matters (measured, ``nodes/main_thread_jobs``): a second thread that has run a torch op
keeps a libgomp pool alive, libgomp then throttles its barrier waits, and every request ran
1.6-2.2× slower than the same reconstruction offline. The node's torch entry points — the
configure step (model set-up and ``precision: auto``'s probe, through
``configure_reconstructor`` and ``precision_report``) and the reconstruction — are recorded
with the thread they run on while the node configures from the test's thread, reconstructs
on request and publishes ``/diagnostics`` on its executor's.
"""

import threading

import pytest
from ros_harness import Ros, tiny_reconstructor, wait

import physgen_ros.nodes.reconstruction_node as node_module
from physgen_ros.nodes.main_thread_jobs import MainThreadJobs


@pytest.fixture
def recorded(monkeypatch):
    """(what, thread ident) of each call of the node's torch entry points."""
    seen: list[tuple[str, int]] = []
    for name in ("precision_report", "configure_reconstructor"):
        real = getattr(node_module, name)

        def spy(*args, _real=real, _name=name, **kwargs):
            seen.append((_name, threading.get_ident()))
            return _real(*args, **kwargs)

        monkeypatch.setattr(node_module, name, spy)
    return seen


def test_configure_reconstruct_and_diagnostics_keep_torch_on_the_jobs_thread(
    grasp_sample, recorded
):
    hand, sensors, arrays, meta = grasp_sample
    rec = tiny_reconstructor(hand, sensors)
    real_reconstruct = rec.reconstruct

    def reconstruct(obs, **kwargs):
        recorded.append(("reconstruct", threading.get_ident()))
        return real_reconstruct(obs, **kwargs)

    rec.reconstruct = reconstruct
    jobs = MainThreadJobs(poll_s=0.01)
    server = threading.Thread(target=jobs.serve, args=(lambda: False,), name="torch")
    server.start()
    assert wait(lambda: jobs.call(threading.get_ident) == server.ident, 10)
    ros = Ros(rec, meta, jobs=jobs)  # configures from this (the test's) thread
    try:
        t = 3_000_000_000
        ros.publish_until_synced(ros.sample(arrays, meta, sensors, t), t)
        answer = ros.trigger()
        assert answer.success, answer.message
        # two diagnostics after the request: the executor's timer has run meanwhile, and the
        # precision it reports is the one resolved at configure
        for _ in range(2):
            status = ros.diagnostic(lambda d: "precision" in d)
            assert status is not None
            assert status["precision"].startswith(("fp32 (", "bf16 ("))
    finally:
        ros.close()
        server.join(timeout=10)
    names = {name for name, _ in recorded}
    assert {"precision_report", "configure_reconstructor", "reconstruct"} <= names
    off_thread = [(name, ident) for name, ident in recorded if ident != server.ident]
    assert not off_thread, f"torch work off the jobs thread: {off_thread}"
