"""Client side: the subscriber library (:mod:`~gaitcast.clients.subscriber`),
``gaitcast tap``, ``record`` (BVH) and ``view`` (browser), and a JavaScript example
in ``js/``. Clients import only :mod:`gaitcast.protocol`, never numba (the
subscriber and ``tap`` not even numpy).
"""
