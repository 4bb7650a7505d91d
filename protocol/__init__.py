"""Wire format v1 (:mod:`gaitcast.protocol.wire`, ``SPEC.md``: msgpack over
ZeroMQ) and the 3-Space serial codec (:mod:`gaitcast.protocol.threespace`).

This package must stay importable without numba or numpy (clients depend on it).
"""
