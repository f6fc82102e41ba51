"""Synthetic data engine: procedural objects and mesh folders, their appearance, grasps,
rendered samples, datasets and sample bags (the renderer it uses is ``geometry.render``).

Offline: it may import every layer of the package; nothing on the live path (``nodes``,
``inference`` and what they import) imports it. Import from the submodules (``shapes``,
``catalog``, ``appearance``, ``grasps``, ``samples``, ``generate``, ``storage``, ``bags``).
"""
