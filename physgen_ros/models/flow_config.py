"""The flow transformer's config: sizes, the condition streams (``image``, ``hand``), the
optional lifted stream, the size presets (``flow_tiny`` / ``flow_small`` / ``flow_base``) and
the paper's stream ablations as config edits. The model itself: ``models.flow``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace

from physgen_ros.models.hand_touch import HandTouchConfig
from physgen_ros.models.image_encoder import ImageEncoderConfig


@dataclass(frozen=True)
class FlowConfig:
    """Flow transformer sizes plus its two condition streams (``image``, ``hand``)."""

    latent_channels: int = 8
    latent_resolution: int = 16
    patch_size: int = 2
    width: int = 192
    depth: int = 6
    heads: int = 6
    mlp_ratio: float = 4.0
    qk_norm: bool = True
    time_scale: float = 1000.0
    time_embed_dim: int = 256
    lifted: bool = False  # the lifted mask-evidence stream (models.flow); off = paper
    lifted_channels: int = 16
    lifted_resolution: int = 64
    # a fifth lifted channel, the baseline's depth prior (geometry.lifted.depth_prior_band):
    # nothing else bounds a hidden object's back; False: the four mask channels (the lifted
    # models made before it)
    lifted_depth_prior: bool = False
    image: ImageEncoderConfig = field(default_factory=ImageEncoderConfig)
    hand: HandTouchConfig = field(default_factory=HandTouchConfig)

    def __post_init__(self) -> None:
        if self.latent_resolution % self.patch_size:
            raise ValueError(f"latent_resolution {self.latent_resolution} not divisible by "
                             f"patch_size {self.patch_size}")
        if self.width % self.heads:
            raise ValueError(f"width {self.width} not divisible by {self.heads} heads")
        if self.time_embed_dim % 2:
            raise ValueError(f"time_embed_dim must be even, got {self.time_embed_dim}")

    @property
    def lifted_in_channels(self) -> int:
        """Channels of the lifted volume this model reads (geometry.lifted)."""
        return 5 if self.lifted_depth_prior else 4

    @property
    def num_tokens(self) -> int:
        return (self.latent_resolution // self.patch_size) ** 3

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> FlowConfig:
        """Nested dict (e.g. from JSON/YAML) → config; unknown keys raise ValueError."""
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown FlowConfig keys: {sorted(unknown)}")
        d = dict(d)
        if isinstance(d.get("image"), dict):
            d["image"] = ImageEncoderConfig.from_dict(d["image"])
        if isinstance(d.get("hand"), dict):
            d["hand"] = HandTouchConfig.from_dict(d["hand"])
        return cls(**d)


def flow_tiny() -> FlowConfig:
    """Seconds-scale tests: 64 latent tokens, 32² canvas."""
    return FlowConfig(
        patch_size=4, width=32, depth=2, heads=2,
        image=ImageEncoderConfig(canvas=32, patch_size=8, width=32, depth=1, heads=2,
                                 mask_patch_size=16),
        hand=HandTouchConfig(touch_channels=4, patch_size=4, width=32),
    )


def flow_small() -> FlowConfig:
    """The CPU-trainable default: 512 latent tokens, 321 image-stream + 512 hand tokens."""
    return FlowConfig(
        patch_size=2, width=160, depth=5, heads=5,
        image=ImageEncoderConfig(canvas=128, patch_size=8, width=128, depth=2, heads=4,
                                 mask_patch_size=16),
        hand=HandTouchConfig(touch_channels=16, patch_size=2, width=128),
    )


def flow_base() -> FlowConfig:
    """For a GPU. TRELLIS-L would be width 1024, 24 blocks, 16 heads, patch 1."""
    return FlowConfig(
        patch_size=2, width=768, depth=12, heads=12,
        image=ImageEncoderConfig(canvas=128, patch_size=8, width=384, depth=6, heads=6,
                                 mask_patch_size=8),
        hand=HandTouchConfig(touch_channels=32, patch_size=2, width=384),
    )


FLOW_PRESETS = {"tiny": flow_tiny, "small": flow_small, "base": flow_base}


def with_ablation(cfg: FlowConfig, name: str) -> FlowConfig:
    """The paper's stream ablations as config edits.

    ``"full"``, ``"vision_only"`` (no hand/touch stream), ``"no_touch"`` (hand only),
    ``"contact_only"`` (C only), ``"distance_only"`` (D only).
    """
    edits = {
        "full": {"enabled": True, "touch": "both"},
        "vision_only": {"enabled": False},
        "no_touch": {"enabled": True, "touch": "none"},
        "contact_only": {"enabled": True, "touch": "contact"},
        "distance_only": {"enabled": True, "touch": "distance"},
    }
    if name not in edits:
        raise ValueError(f"unknown ablation {name!r}; choose from {sorted(edits)}")
    return replace(cfg, hand=replace(cfg.hand, **edits[name]))
