"""Motion data and the model: BVH I/O, skeletons, virtual IMU, features (and later
segmentation, registration, the hierarchical HMM, its kernels and model files).

Training and the runtime share this code, so features are computed one way only.
``models`` never imports ``daemon`` or ``clients``.
"""
