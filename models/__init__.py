"""Motion data and the model, by stage (training and the runtime share this code,
so features are computed one way only):

- :mod:`~gaitcast.models.motion`: motion data: BVH I/O, skeletons, the canonical
  body, joint maps, retargeting, corpora and the bundled sample takes;
- :mod:`~gaitcast.models.sensor`: the sensor: the virtual IMU synthesised from
  motion, the anti-alias filter and decimation, the 30 Hz features, IMU files;
- :mod:`~gaitcast.models.learning`: learning: foot contacts, gait-phase
  segmentation, registration, the hierarchical HMM and its model files, training
  (the HMM and the learned estimator);
- :mod:`~gaitcast.models.runtime`: the runtime: numba kernels, the learned
  estimator's inference, the reconstructor, post-processing, the benchmark;
- :mod:`~gaitcast.models.evaluation`: evaluation: scoring with baselines on the
  same frames, cross-subject and cross-corpus protocols, oracle lookups.

:mod:`~gaitcast.models.quat`, :mod:`~gaitcast.models.progress` and
:mod:`~gaitcast.models.plots` serve every stage. ``models`` never imports
``daemon`` or ``clients``.
"""
