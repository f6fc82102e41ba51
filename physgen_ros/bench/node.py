"""``physgen bench node``: the live reconstruction node over real DDS, as the robot runs it.

The node runs in its own process (its console script, ``reconstruction_node``), in a private
namespace so the bench cannot talk to a robot on the same ROS domain. A probe in this process
streams a data-engine grasp sample (can seed 11, grasp seed 3, 320×240) on the six inputs at
realistic rates — camera group 15 Hz, joint_states and tactile 100 Hz — and measures:

- ``idle_cpu_percent``: the node process's CPU time (``/proc/<pid>/stat``, all threads) over
  ``idle_s`` of streaming without requests, in percent of one core;
- ``trigger_to_marker_ms_*``: from calling ``~/reconstruct`` to the Marker arriving at the
  probe (raw bytes, no deserialisation), ``repeats`` times, 1 s apart, while the inputs keep
  streaming;
- ``peak_rss_mb``: the node process's peak resident memory (``VmHWM``) at the end;
- ``offline_ms_median``: the same reconstruction (same sample, model and sampler settings)
  called directly in this process, without ROS, before the node starts and after it stops,
  and ``trigger_over_offline``: the node's trigger → Marker median over it. Issue 15's target
  (≤ 1.3) compares the two; measured in one run they share the machine's moment (the same
  machine's K = 1 time drifted 2.4-3.6 s within minutes, so a ratio to another run's figure
  is noise).

The model is the given checkpoint, else the shipped one; without a shipped checkpoint the
node runs tiny untrained models (written to a temporary checkpoint) and ``model`` says so:
then the timings are the node's overhead with a mesh of untrained size, not the real model's.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from physgen_ros.bench.benchmark import machine_info, time_calls
from physgen_ros.bench.node_probe import CAMERA_HZ, JOINTS_HZ, TACTILE_HZ, Probe

CAMERA_FRAME = "camera_color_optical_frame"
START_TIMEOUT_S = 120.0  # node start: imports, checkpoint, hand model
REQUEST_TIMEOUT_S = 600.0
SETTLE_S = 2.0  # streaming before the idle window: the node's first callbacks import and warm up
# Between requests, as a robot asks.
REQUEST_GAP_S = 1.0


def write_tiny_checkpoint(folder: str | Path, hand: str = "icub_left_hand_mk3") -> Path:
    """A Stage A checkpoint folder of tiny untrained models (``vae_tiny``, ``flow_tiny``)."""
    from physgen_ros.models.checkpoint import save_checkpoint
    from physgen_ros.models.flow import FlowTransformer
    from physgen_ros.models.flow_config import flow_tiny
    from physgen_ros.models.vae import StructureVAE, vae_tiny

    folder = Path(folder)
    save_checkpoint(folder / "vae", StructureVAE(vae_tiny()))
    save_checkpoint(folder / "flow", FlowTransformer(flow_tiny()))
    (folder / "stage_a.json").write_text(json.dumps({"hand": hand}))
    return folder


def bench_sample() -> tuple[Any, Any, dict, dict]:
    """(hand, sensors, arrays, meta): one grasp sample of the data engine (can seed 11, grasp
    seed 3) at the dataset's 320×240."""
    import torch

    from physgen_ros.data.grasps import GraspConfig, synthesize_grasps
    from physgen_ros.data.samples import SampleConfig, grasp_samples
    from physgen_ros.data.shapes import make_object
    from physgen_ros.geometry.posed_sdf import build_object_volume
    from physgen_ros.hand.model import HandModel
    from physgen_ros.touch.sensor_file import load_sensor_file

    torch.manual_seed(0)
    hand = HandModel.from_description()
    sensors = load_sensor_file(hand.description.sensors_path())
    obj = make_object("can", 11)
    cfg = GraspConfig(candidates=12, steps=120, max_grasps=1)
    grasp = synthesize_grasps(hand, sensors, obj.mesh, seed=3, cfg=cfg)[0]
    # the object volume only feeds the sample's ground-truth SDF, which the node never sees
    volume = build_object_volume(obj.mesh.vertices, obj.mesh.faces, resolution=48)
    samples = grasp_samples(
        obj, volume, grasp, 0, hand, sensors, 1, np.random.default_rng(0), SampleConfig()
    )
    arrays, meta = next(samples)
    return hand, sensors, arrays, meta


def offline_call(path: Path, params: dict[str, Any], arrays: dict, meta: dict) -> Any:
    """A no-argument call of ``Reconstructor.reconstruct`` on the bench sample with the node's
    sampler settings, timed before the node starts and after it stops: the floor the node is
    measured against. Loaded once; the model stays idle in this process while the node runs."""
    from physgen_ros.data.samples import sample_observation
    from physgen_ros.inference.pipeline import Reconstructor
    from physgen_ros.nodes.parameters import PARAMETERS, configure_reconstructor

    rec = Reconstructor.from_checkpoint(str(path))
    configure_reconstructor(rec, {**PARAMETERS, **params})
    return functools.partial(rec.reconstruct, sample_observation(arrays, meta))


def _node_command() -> list[str]:
    """The console script beside this interpreter (or on PATH); else the same via ``-c``."""
    script = Path(sys.executable).with_name("reconstruction_node")
    if not script.is_file():
        found = shutil.which("reconstruction_node")
        script = Path(found) if found else None
    if script is not None:
        return [sys.executable, str(script)]
    code = "from physgen_ros.nodes.reconstruction_main import main; main()"
    return [sys.executable, "-c", code]


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process, all its threads [s] (``/proc/<pid>/stat``)."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0  # kB
    raise RuntimeError(f"no VmHWM in /proc/{pid}/status")


def bench_node(
    checkpoint: str | None = None,
    repeats: int = 5,
    steps: int | None = None,
    *,
    idle_s: float = 5.0,
    node_params: dict[str, Any] | None = None,
) -> dict:
    """Benchmark the reconstruction node in its own process; one flat dict (a JSON line).

    Keys: ``trigger_to_marker_ms_median``/``_min``/``_max``, ``service_ms_median`` (until the
    service answered), ``offline_ms_median`` / ``offline_ms`` / ``trigger_over_offline`` (the
    same reconstruction without ROS, before and after the node),
    ``idle_cpu_percent`` (of one core, over ``idle_s`` of streaming inputs),
    ``peak_rss_mb``, ``faces`` (of the last mesh), ``last_reply`` (the last Trigger answer),
    ``node_exit_code`` (after SIGINT),
    ``node_log_tail`` (the end of the node's output when that code is not 0, else empty),
    ``model`` (which checkpoint, or the tiny untrained fallback), ``steps`` (None: the
    node's default), ``node_input_rates_hz`` (as the node counted them while idle), plus
    machine facts.
    """
    from scipy.spatial.transform import Rotation

    from msg_adapters.factory import RclpyFactory
    from physgen_ros.data.bags import sample_messages
    from physgen_ros.resources import default_checkpoint

    if repeats < 1:
        raise ValueError(f"repeats must be ≥ 1, got {repeats}")
    if steps is not None and steps < 1:
        raise ValueError(f"steps must be ≥ 1, got {steps}")
    with tempfile.TemporaryDirectory(prefix="physgen_bench_node_") as tmp:
        tmp = Path(tmp)
        # Step 1: the model
        if checkpoint is not None:
            model, path = f"checkpoint {checkpoint}", Path(checkpoint)
        else:
            try:
                path = default_checkpoint()
                model = f"shipped checkpoint {path}"
            except FileNotFoundError:
                path = write_tiny_checkpoint(tmp / "tiny")
                model = "tiny untrained models (no shipped checkpoint yet)"

        # Step 2: the sample and its messages; the node's mount is the sample's
        hand, sensors, arrays, meta = bench_sample()
        root = np.asarray(meta["camera_T_root"])
        params: dict[str, Any] = {
            "checkpoint": str(path),
            "camera_T_root_xyz": root[:3, 3].tolist(),
            "camera_T_root_rpy": Rotation.from_matrix(root[:3, :3]).as_euler("xyz").tolist(),
        }
        if steps is not None:
            params["steps"] = int(steps)
        params.update(node_params or {})  # e.g. input_poll_rate; reported as node_params
        params_file = tmp / "params.yaml"
        params_file.write_text(yaml.safe_dump({"/**": {"ros__parameters": params}}))
        msgs = sample_messages(
            RclpyFactory(),
            arrays,
            meta,
            sensors,
            hand.root_link,
            time.time_ns(),
            1_000_000,
            CAMERA_FRAME,
        )

        # the floor, before the node starts (and again after it stops)
        call = offline_call(path, params, arrays, meta)
        offline = time_calls(call, repeats, warmup=1).tolist()
        _log(time.monotonic(), f"offline reconstruct: {[round(t) for t in offline]} ms")

        # Step 3: the node in its own process, in a namespace of its own
        namespace = f"/physgen_bench_{os.getpid()}"
        cmd = [
            *_node_command(),
            "--ros-args",
            "-r",
            f"__ns:={namespace}",
            "--params-file",
            str(params_file),
        ]
        log_path = tmp / "node.log"
        with log_path.open("w") as log:
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        probe = None
        t_start = time.monotonic()
        _log(t_start, f"node started (pid {proc.pid}), model: {model}")
        try:
            probe = Probe(namespace, msgs)
            if not probe.client.wait_for_service(timeout_sec=START_TIMEOUT_S):
                raise RuntimeError(f"the node did not start; its log:\n{_tail(log_path)}")
            _log(t_start, "service up; streaming the inputs")
            probe.start_streaming()

            # Step 4: idle CPU with the inputs streaming
            time.sleep(SETTLE_S)
            cpu0, t0 = _cpu_seconds(proc.pid), time.monotonic()
            time.sleep(idle_s)
            cpu1, t1 = _cpu_seconds(proc.pid), time.monotonic()
            idle_cpu = 100.0 * (cpu1 - cpu0) / (t1 - t0)
            rates = probe.node_rates()
            _log(t_start, f"idle CPU {idle_cpu:.1f} % of a core; node input rates {rates}")

            # Step 5: trigger → Marker received
            latencies, service_ms = [], []
            for i in range(repeats):
                if i:
                    time.sleep(REQUEST_GAP_S)
                n_before = len(probe.markers)
                probe.marker_arrived.clear()
                start = time.perf_counter()
                try:
                    answer = probe.trigger(REQUEST_TIMEOUT_S, lambda: proc.poll() is None)
                except RuntimeError as exc:
                    raise RuntimeError(f"{exc}; its log:\n{_tail(log_path)}") from exc
                service_ms.append((time.perf_counter() - start) * 1e3)
                _log(t_start, f"request {i + 1}: {service_ms[-1]:.0f} ms: {answer.message}")
                if not answer.success:
                    raise RuntimeError(
                        f"the node refused the request: {answer.message}\n{_tail(log_path)}"
                    )
                deadline = time.monotonic() + 60.0
                while len(probe.markers) == n_before:
                    if time.monotonic() > deadline:
                        raise TimeoutError("the Marker did not arrive within 60 s")
                    probe.marker_arrived.wait(0.25)
                    probe.marker_arrived.clear()
                latencies.append((probe.markers[n_before][0] - start) * 1e3)
            peak_rss = _peak_rss_mb(proc.pid)
            faces = _marker_faces(probe.markers[-1][1])
        finally:
            if probe is not None:
                probe.close()
            exit_code = _stop(proc)
            # what the node printed, kept only when it did not shut down cleanly (CI once saw
            # an exit code 1 with nothing to say why)
            node_log_tail = "" if exit_code == 0 else _tail(log_path, 4000)
        offline += time_calls(call, repeats, warmup=0).tolist()
        del call
        _log(t_start, f"offline reconstruct after the node: {[round(t) for t in offline]} ms")

    trigger_ms = float(np.median(latencies))
    offline_ms = float(np.median(offline))

    return {
        "bench": "node",
        "model": model,
        "steps": steps,
        "repeats": repeats,
        "node_params": dict(node_params or {}),
        "trigger_to_marker_ms_median": round(trigger_ms, 1),
        "trigger_to_marker_ms_min": round(float(np.min(latencies)), 1),
        "trigger_to_marker_ms_max": round(float(np.max(latencies)), 1),
        "service_ms_median": round(float(np.median(service_ms)), 1),
        "offline_ms_median": round(offline_ms, 1),
        "offline_ms": [round(t, 1) for t in offline],
        "trigger_over_offline": round(trigger_ms / offline_ms, 2),
        "idle_cpu_percent": round(idle_cpu, 1),
        "idle_window_s": round(t1 - t0, 2),
        "input_rates_hz": {"camera": CAMERA_HZ, "joint_states": JOINTS_HZ, "tactile": TACTILE_HZ},
        "node_input_rates_hz": rates,
        "peak_rss_mb": round(peak_rss, 1),
        "faces": faces,
        "last_reply": answer.message,  # the Trigger's answer: model version, stages, views
        "image": f"{arrays['rgb'].shape[1]}x{arrays['rgb'].shape[0]}",
        "node_process": "subprocess (reconstruction_node console script)",
        "node_exit_code": exit_code,  # after SIGINT: 0 is a clean shutdown
        "node_log_tail": node_log_tail,  # empty after a clean shutdown
        **machine_info(),
    }


def _log(t0: float, message: str) -> None:
    """Progress on stderr (stdout carries the one JSON line)."""
    print(f"[bench node {time.monotonic() - t0:7.1f} s] {message}", file=sys.stderr, flush=True)


def _marker_faces(raw: bytes) -> int:
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import Marker

    return len(deserialize_message(raw, Marker).points) // 3


def _tail(log_path: Path, n: int = 2000) -> str:
    return log_path.read_text(errors="replace")[-n:]


def _stop(proc: subprocess.Popen) -> int:
    """SIGINT (the node's clean shutdown), then SIGKILL if it lingers; the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode
