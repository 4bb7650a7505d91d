"""Motion data and the model: BVH I/O, skeletons, virtual IMU, features,
segmentation, registration, the hierarchical HMM and its model files (training),
and the runtime: numba kernels, the reconstructor, evaluation and benchmarks.

Training and the runtime share this code, so features are computed one way only.
``models`` never imports ``daemon`` or ``clients``.
"""
