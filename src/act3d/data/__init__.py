"""Demonstration data: on-disk format, keyposes, training samples, RLBench import.

- :mod:`act3d.data.schema`   ``Demo`` / ``CameraFrames``, the HDF5 key table, validation
- :mod:`act3d.data.store`    ``DemoWriter`` (append, crash-safe), ``DemoReader`` (lazy), ``validate_file``
- :mod:`act3d.data.keyposes` ``detect_keyposes`` (the Act3D / PerAct keypose rule)
- :mod:`act3d.data.dataset`  ``KeyposeDataset`` and ``collate`` (model input conventions)
- :mod:`act3d.data.augment`  rescale-crop and yaw augmentation on torch tensors
- :mod:`act3d.data.bounds`   ``WorkspaceBounds``, ``compute_bounds``
- :mod:`act3d.data.rlbench`  RLBench episode folders -> demo file, without RLBench installed
- :mod:`act3d.data.feature_cache`  keyed storage for cached frozen-backbone features

Submodules are imported explicitly (``from act3d.data.store import DemoWriter``), so importing this
package stays cheap (no torch).
"""
