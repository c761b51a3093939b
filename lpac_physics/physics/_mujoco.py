"""The ``mujoco`` module, imported with SIGINT blocked (``from lpac_physics.physics._mujoco
import mujoco``).

With ``MUJOCO_GL`` unset, importing mujoco on Linux loads its GLFW binding, whose import starts
child Pythons (``sys.executable -c``) to probe the GLFW libraries' versions. A terminal's
Ctrl-C reaches them too: one caught starting up died with a "Fatal Python error" on the
terminal, and in this process a KeyboardInterrupt inside mujoco's start came out as
ImportError("initialization failed"). With SIGINT blocked during the import the probes start
with it blocked (the mask survives exec), and a Ctrl-C meanwhile is raised here right after.
"""

from __future__ import annotations

from lpac_physics.parallel import sigint_blocked

with sigint_blocked():
    import mujoco

__all__ = ["mujoco"]
