"""Training: experiment configs, the generic trainer, and the per-model entry points.

- ``config``: frozen-dataclass sections and the YAML/JSON loader with dotted overrides (the
  dataclass ↔ dict conversion underneath is ``models.config_io``, which checkpoints share).
- ``trainer``: :func:`~physgen_ros.train.trainer.fit` — AdamW, clipping, EMA, warmup, resume,
  logs and curves, validation, one process or several under ``torchrun`` (DDP).
- ``state``, ``distributed``, ``logs``: the pieces ``fit`` is made of.
- ``vae``: ``main(cfg)`` for ``physgen train vae``.

Offline: it may import every layer of the package; nothing on the live path imports it.
Kept import-free: import from the submodules.
"""
