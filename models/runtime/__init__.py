"""The runtime: numba kernels, the learned estimator's inference, the reconstructor (one pose per 30 Hz frame), post-processing, the benchmark."""
