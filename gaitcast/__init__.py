"""gaitcast: one IMU on the right shin -> a live full-body animation stream.

Sub-packages (each a folder of the repository, see ``design.md``):

- :mod:`gaitcast.models`   motion data, virtual IMU, features (training and runtime share them)
- :mod:`gaitcast.protocol` wire format and the 3-Space serial codec
- :mod:`gaitcast.daemon`   the long-running process
- :mod:`gaitcast.clients`  subscriber library and tools
"""

__version__ = "0.1.0"
