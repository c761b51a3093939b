"""What every robot-facing layer shares: the ``Observation`` a controller gets, the
``Controller`` protocol, velocity commands, the ``Backend`` protocol of the robots a run loop
drives, and the paper's CVT controllers with their control law."""
