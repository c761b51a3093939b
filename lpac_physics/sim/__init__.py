"""The run loop, the kinematic backend, and running scenarios and evaluations."""
