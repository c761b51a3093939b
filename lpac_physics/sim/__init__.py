"""Controllers' protocol, the kinematic backend and the run loop."""
