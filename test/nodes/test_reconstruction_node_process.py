"""The ``reconstruction_node`` console script as the robot runs it: its own process, the shipped
model, inputs streamed over DDS at their real rates (camera group 15 Hz, joint_states and
tactile 100 Hz), requests on ``~/reconstruct``, SIGINT at the end.

This is the path that once broke (rclpy's MultiThreadedExecutor fell behind 100 Hz
inputs: 0.7 Hz taken, joint_states 0.8 s stale, requests refused and then never answered), so
it checks what the robot stack relies on: every request is answered with success, the Marker
arrives, the node takes its inputs at their rates, and it shuts down cleanly. Timings are the
benchmark's business (``physgen bench node``), not asserted here.
"""

import json

from physgen_ros.bench.node import bench_node
from physgen_ros.bench.node_probe import CAMERA_HZ, JOINTS_HZ, TACTILE_HZ
from physgen_ros.resources import default_checkpoint


def test_console_script_node_answers_every_request_at_full_input_rates():
    shipped = default_checkpoint()  # the shipped model must be there
    out = bench_node(repeats=2, steps=2, idle_s=3.0)  # raises on a refusal, a hang, a death
    assert out["model"].startswith("shipped checkpoint")
    version = json.loads((shipped / "stage_a.json").read_text())["version"]
    assert out["last_reply"].startswith(f"model {version}: reconstructed in ")
    assert out["faces"] > 100
    rates = out["node_input_rates_hz"]
    # counted by the node over the last second of the idle window; half the rate is a
    # generous floor on a busy 2-core machine (the broken executor took 0.7 Hz)
    assert rates["joint_states"] >= JOINTS_HZ / 2 and rates["tactile"] >= TACTILE_HZ / 2
    assert all(rates[k] >= CAMERA_HZ / 2 for k in ("image", "camera_info", "object_mask"))
    assert out["node_exit_code"] == 0, out["node_log_tail"]
