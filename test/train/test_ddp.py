"""The multi-process path: two CPU processes under torchrun (gloo) train in lockstep."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import torch
from safetensors.torch import load_file

from physgen_ros.models.config_io import to_dict
from physgen_ros.models.vae import StructureVAE
from physgen_ros.train.state import load_train_state, seed_everything

WORKER = Path(__file__).with_name("ddp_worker.py")


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_gloo_processes_end_with_identical_weights(make_cfg, tmp_path):
    cfg = make_cfg("schedule.steps=2", "schedule.val_every=2")
    config = tmp_path / "ddp.json"
    config.write_text(json.dumps(to_dict(cfg)))
    port = _free_port()
    env = {**os.environ, "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)}
    env["OMP_NUM_THREADS"] = "1"
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--nnodes=1", "--nproc_per_node=2",
        "--master_addr=127.0.0.1", f"--master_port={port}", str(WORKER), str(config),
    ]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]

    out = Path(cfg.out)
    r0 = load_file(str(out / "rank0_of_2.safetensors"))
    r1 = load_file(str(out / "rank1_of_2.safetensors"))
    assert r0.keys() == r1.keys()
    assert all(torch.equal(r0[k], r1[k]) for k in r0)  # gradients were averaged: lockstep
    state = load_train_state(out / "train_state.pt")
    assert state["step"] == 2 and all(torch.equal(state["model"][k], r0[k]) for k in r0)
    # The weights moved from their (seeded, shared) initial values.
    seed_everything(cfg.seed)
    init = StructureVAE(cfg.model.build()).state_dict()
    assert any(not torch.equal(init[k], r0[k]) for k in r0)
    # Rank 0 alone logs: one row per step, plus one validation row.
    rows = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [(r["step"], r["split"]) for r in rows] == [(1, "train"), (2, "train"), (2, "val")]
