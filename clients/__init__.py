"""Subscriber library and client tools (tap, record, view, broker).

Nothing here yet: it arrives with the end-to-end daemon issue. Clients import only
:mod:`gaitcast.protocol`, never numba.
"""
