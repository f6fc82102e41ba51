"""The variants of issue 29's ablation at equal budget (``config/train_flow_ablation.yaml``).

Each variant is the one recipe with these overrides; only the streams differ. The paper's
configuration has no lifted stream (our extension); its other extensions are inference
settings (the fusion, the fill), which a single-view evaluation does not use.

    python -m physgen_ros.train.ablation_variants no_touch   # its overrides, one line
"""

from __future__ import annotations

import sys

CONFIG = "config/train_flow_ablation.yaml"
VARIANTS: dict[str, tuple[str, ...]] = {
    "full": (),
    "no_touch": ("ablation=no_touch",),
    # no hand/touch stream, so nothing for the recipe's 5x hand_encoder learning rate to name
    "vision_only": ("ablation=vision_only", "optim.lr_scale_prefixes=[]"),
    "paper": ("model.lifted=false", "model.lifted_depth_prior=false"),
}


def variant_overrides(name: str) -> list[str]:
    """The overrides of variant ``name`` (its own ``out`` folder first)."""
    if name not in VARIANTS:
        raise ValueError(f"unknown variant {name!r}: choose from {sorted(VARIANTS)}")
    return [f"out=runs/flow_ablation_{name}", *VARIANTS[name]]


if __name__ == "__main__":
    print(" ".join(variant_overrides(sys.argv[1])))
