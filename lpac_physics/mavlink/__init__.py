"""PX4-compatible MAVLink 2 on UDP: each MuJoCo drone as a PX4 vehicle (``server``), and an
offboard driver that flies PX4 vehicles with the coverage controllers (``driver``).

Inside the package everything is in the world's ENU frame; NED/FRD exist only in ``frames`` and
in the messages built and read by ``telemetry`` and ``vehicle``. pymavlink is the codec.
"""
