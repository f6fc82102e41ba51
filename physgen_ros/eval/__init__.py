"""Evaluation: reconstruction and pose metrics (``metrics``, ``pose_metrics``), the geometric
baseline, the protocol over methods × held-out samples × seeds with its noise settings,
predictions, reports and qualitative figures, and the guidance study.

Offline: it may import every layer of the package but ``replay`` and ``bench`` (replay uses its
metrics); nothing on the live path imports it. Import from the submodules.
"""
