"""Multi-agent interfaces to the coverage task (``pip install -e ".[marl]"``)."""

from __future__ import annotations

from lpac_physics.errors import MissingPackageError

try:
    from lpac_physics.envs.coverage_env import CoverageParallelEnv, LPACAgents, parallel_env
except ImportError as err:  # pettingzoo or gymnasium missing
    if err.name not in ("pettingzoo", "gymnasium"):
        raise
    raise MissingPackageError(
        f"lpac_physics.envs needs {err.name}; install it with `pip install -e \".[marl]\"`"
    ) from None

__all__ = ["CoverageParallelEnv", "LPACAgents", "parallel_env"]
