"""The long-running process: serial reader, decimation, pipeline, publisher, emulator.

Nothing here yet: it arrives with the sensor-path and end-to-end daemon issues. The
30 Hz decimator it will use lives in :mod:`gaitcast.models.sensor.decimate`, shared with
training so both paths compute features the same way.
"""
