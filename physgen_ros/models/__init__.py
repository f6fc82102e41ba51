"""Stage A models.

``vae`` (Structure-VAE) and ``vae_loss``; ``flow`` (the flow-matching transformer and its
condition/CFG helpers) with ``flow_config`` (its config, presets and ablations) and its
condition encoders ``image_encoder`` (image tokens, mask tokens, mask-weight bias),
``hand_touch`` (eq. fuse_hand_touch) and the optional ``dinov2`` backbone from a local file;
``flow_matching`` (interpolation, target, loss, x̂0); ``layers`` (shared transformer pieces);
``precision`` (fp32 / bf16 autocast); ``checkpoint`` (the one checkpoint format and loader) and
``config_io`` (config dataclasses ↔ the dicts of its ``config.json``).

May import torch (and safetensors, numpy) and itself; nothing else of physgen_ros.
"""
