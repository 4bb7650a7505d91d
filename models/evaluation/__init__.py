"""Evaluation: scoring a model and the baselines on the same frames, the cross-subject and cross-corpus protocols, oracle lookups."""
