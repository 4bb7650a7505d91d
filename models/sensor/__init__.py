"""The sensor: the virtual shin IMU synthesised from motion, the anti-alias filter and decimation to 30 Hz, the features, IMU sample files."""
