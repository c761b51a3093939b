"""lpac-physics: LPAC multi-robot coverage control, from the paper's kinematic world upward.

Start at ``lpac_physics.config.Scenario`` and ``lpac_physics.sim.experiment.run_scenario``; the
command line is ``lpac-physics`` (``lpac_physics.cli``).
"""

__version__ = "0.1.0"
