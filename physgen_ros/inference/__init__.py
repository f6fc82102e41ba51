"""Inference: Observation → Reconstruction, the one path the live node, bag replay and the CLI
share (``pipeline``): the conditioning canvas (``conditioning``), the guided Euler sampler
(``sampler``) with its physics energies (``physics``) and the bounded hand-pose refinement
(``hand_refine``), the physical diagnostics every reconstruction reports (``diagnostics``), and
turning messages into observations (``observation_builder``, ``sync``).

May import ``models``, ``hand``, ``touch``, ``geometry``, ``msg_adapters`` and
``physgen_ros.resources``; never the offline world (``data``, ``train``, ``eval``, ``bench``).
Import from the submodules.
"""
