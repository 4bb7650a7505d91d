"""Wire format v1 (msgpack over ZeroMQ) and the 3-Space serial codec.

Nothing here yet: the serial codec arrives with the sensor-path issue, the wire
format with the end-to-end daemon issue. This package must stay importable without
numba (clients depend on it).
"""
