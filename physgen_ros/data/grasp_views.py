"""The views of each grasp in a dataset folder: the data engine renders every grasp from
several random viewpoints, stored one after the other. Used by the evaluation by number of
views (``eval.multiview``) and by ``physgen data to-bag --views``: a reference sample and the
next views of its grasp in folder order, wrapping around (deterministic).
"""

from __future__ import annotations

from typing import Any


class GraspViews:
    """Dataset indices of every grasp's views, by (object, grasp) in folder order."""

    def __init__(self, ds: Any) -> None:
        self.ds = ds
        self._groups: dict[tuple, list[int]] = {}
        self._key: dict[int, tuple] = {}
        for i in range(len(ds)):
            meta = ds.metadata(i)
            if meta.get("kind") != "grasp":
                continue
            key = (meta.get("object", {}).get("instance_id"), meta.get("grasp_index"))
            self._groups.setdefault(key, []).append(i)
            self._key[i] = key

    def group(self, idx: int) -> list[int]:
        """Every view of ``idx``'s grasp (``idx`` included), in folder order."""
        return list(self._groups[self._key[idx]])

    def frames(self, idx: int, n: int) -> list[int]:
        """The n − 1 views after ``idx`` of its grasp (wrapping); ValueError when the grasp
        has fewer than n views."""
        group = self._groups[self._key[idx]]
        if len(group) < n:
            raise ValueError(f"sample {idx}'s grasp has {len(group)} views, {n} asked for")
        at = group.index(idx)
        return [group[(at + j) % len(group)] for j in range(1, n)]
