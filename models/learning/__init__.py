"""Learning: foot contacts, gait-phase segmentation, registration, the hierarchical HMM and its model files, training of the HMM and the learned estimator."""
