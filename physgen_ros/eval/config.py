"""One evaluation run's config (:class:`EvalConfig`, read from ``config/eval_*.yaml``), the
methods it can compare, and the occlusion bins results are stratified by.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field

from physgen_ros.eval.noise import NoiseSpec

#: the shipped model with an input left out at test time (``Reconstructor.reconstruct``'s
#: ``drop``): the paper's Table 4 claim read without retraining; the trained variants of the
#: same names without "ours_" are ``variants``
INPUT_DROPS = {
    "ours_no_touch": ("touch",),
    "ours_no_hand": ("hand",),
    "ours_vision_only": ("hand", "touch"),
}
METHODS = ("ours", "ours_no_guidance", *INPUT_DROPS, "baseline")
MODEL_METHODS = frozenset({"ours", "ours_no_guidance", *INPUT_DROPS})


@dataclass(frozen=True)
class EvalConfig:
    """One evaluation run.

    test : dataset folder (``ShardedDataset``) of grasp samples; max_samples : first N grasp
    samples (None: all); seeds : one prediction per seed and sample; methods : among
    :data:`METHODS`; checkpoint : Stage A folder for ``Reconstructor.from_checkpoint`` (None:
    model methods need a reconstructor passed to :func:`run_eval`, else they are skipped);
    bins : K equal-width occlusion bins over [0, 1]; k : best-of-K of the model methods;
    variants : method name → Stage A folder, each evaluated like ``ours``; noise : input noise
    settings (:class:`~physgen_ros.eval.noise.NoiseSpec` or ``{name, kind, magnitude}``);
    qualitative : rows of ``qualitative.png`` (0: none); sample_stride : every n-th grasp
    sample of ``test`` (applied before ``max_samples``: views of every grasp, spread over the
    folder); samples_per_bin : at most this many samples per occlusion bin, evenly spread
    over each bin's samples in folder order (None: all) — the held-out views are mostly
    lightly occluded, so a budget spent evenly over the folder leaves B4/B5 nearly empty;
    noise_methods : the methods rerun under each noise setting (None: all); views : numbers
    of frames of the same grasp each method fuses (the reference sample, then the next views
    of its grasp in the folder's order, wrapping: ``protocol.grasp_frames``); 1 is the
    single-view protocol, and a method with n > 1 frames is reported as ``method@nv``
    (:func:`view_method`); depth_prior : the multi-view carve's depth band
    (``eval.baseline``).
    """

    test: str
    max_samples: int | None = None
    sample_stride: int = 1
    samples_per_bin: int | None = None
    noise_methods: tuple[str, ...] | None = None
    seeds: tuple[int, ...] = (42,)
    methods: tuple[str, ...] = METHODS
    checkpoint: str | None = None
    bins: int = 5
    k: int = 1
    variants: dict[str, str] = field(default_factory=dict)
    noise: tuple[NoiseSpec, ...] = ()
    qualitative: int = 6
    metric_kwargs: dict = field(default_factory=dict)  # evaluate_reconstruction counts (tests)
    views: tuple[int, ...] = (1,)
    depth_prior: str = "reference"

    def __post_init__(self) -> None:
        object.__setattr__(self, "test", str(self.test))
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))
        object.__setattr__(self, "methods", tuple(str(m) for m in self.methods))
        if self.checkpoint is not None:
            object.__setattr__(self, "checkpoint", str(self.checkpoint))
        if self.noise_methods is not None:
            object.__setattr__(self, "noise_methods", tuple(str(m) for m in self.noise_methods))
            unknown = [m for m in self.noise_methods if m not in (*self.methods, *self.variants)]
            if unknown:
                raise ValueError(f"noise_methods {unknown} are not among the methods or variants")
        if self.samples_per_bin is not None and self.samples_per_bin < 1:
            raise ValueError(f"samples_per_bin must be ≥ 1 or None, got {self.samples_per_bin}")
        if self.sample_stride < 1:
            raise ValueError(f"sample_stride must be ≥ 1, got {self.sample_stride}")
        if not isinstance(self.variants, Mapping):
            raise ValueError(f"variants must map method names to folders, got {self.variants!r}")
        object.__setattr__(self, "variants", {str(k): str(v) for k, v in self.variants.items()})
        object.__setattr__(
            self,
            "noise",
            tuple(
                n if isinstance(n, NoiseSpec) else NoiseSpec.from_dict(dict(n)) for n in self.noise
            ),
        )
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown:
            raise ValueError(f"unknown methods {unknown}; choose from {list(METHODS)}")
        if not self.methods and not self.variants:
            raise ValueError("methods must not be empty")
        if len(set(self.methods)) != len(self.methods):
            raise ValueError(f"methods are repeated: {list(self.methods)}")
        clash = [v for v in self.variants if v in METHODS or not v]
        if clash:
            raise ValueError(f"variant names must be new method names, got {clash}")
        names = [n.name for n in self.noise]
        if len(set(names)) != len(names):
            raise ValueError(f"noise names are repeated: {names}")
        if not self.seeds:
            raise ValueError("seeds must not be empty")
        if self.bins < 1:
            raise ValueError(f"bins must be ≥ 1, got {self.bins}")
        if self.k < 1:
            raise ValueError(f"k must be ≥ 1, got {self.k}")
        if self.max_samples is not None and self.max_samples < 1:
            raise ValueError(f"max_samples must be ≥ 1 or None, got {self.max_samples}")
        object.__setattr__(self, "views", tuple(int(v) for v in self.views))
        if not self.views or min(self.views) < 1 or len(set(self.views)) != len(self.views):
            raise ValueError(f"views must be distinct numbers of frames ≥ 1, got {self.views}")
        if self.qualitative < 0:
            raise ValueError(f"qualitative must be ≥ 0, got {self.qualitative}")

    @classmethod
    def from_dict(cls, data: dict) -> EvalConfig:
        unknown = set(data) - {f for f in cls.__dataclass_fields__}
        if unknown:
            raise ValueError(f"unknown EvalConfig keys: {sorted(unknown)}")
        return cls(**data)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["seeds"], d["methods"] = list(self.seeds), list(self.methods)
        d["views"] = list(self.views)
        d["noise"] = [asdict(n) for n in self.noise]
        if self.noise_methods is not None:
            d["noise_methods"] = list(self.noise_methods)
        return d

    @property
    def bin_names(self) -> list[str]:
        return [f"B{i + 1}" for i in range(self.bins)]


def occlusion_bin(ratio: float, bins: int = 5) -> str:
    """``"B1"``…``"BK"`` of an occlusion ratio in [0, 1] (equal width, 1.0 falls in BK)."""
    r = float(ratio)
    if not (0.0 <= r <= 1.0):
        raise ValueError(f"occlusion ratio must be in [0, 1], got {r}")
    return f"B{min(int(r * bins), bins - 1) + 1}"


def view_method(method: str, views: int) -> str:
    """The reported name of ``method`` fusing ``views`` frames (``ours``, ``ours@3v``)."""
    return method if views == 1 else f"{method}@{views}v"


def split_view_method(name: str) -> tuple[str, int]:
    """Inverse of :func:`view_method`."""
    base, sep, tail = name.rpartition("@")
    if sep and tail.endswith("v") and tail[:-1].isdigit():
        return base, int(tail[:-1])
    return name, 1
