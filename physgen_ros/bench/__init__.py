"""Benchmarks behind ``physgen bench``: the SDF of the hand mesh, the data engine's samples per
minute and Stage A inference (``benchmark``, with the shared timing helpers), the posed hand
SDF (``hand_sdf``), and the live node over real DDS (``node``, ``node_probe``). Each prints one
JSON line; benchmarks measure, tests check correctness.

Offline: it may import every layer of the package; nothing imports it but the CLI. Import
from the submodules.
"""
