"""The ``lpac-physics`` console script: a Ctrl-C while the command line's modules are still
loading (PyTorch, MuJoCo, Numba: a second or more) ends as one during the command does, with
``lpac-physics: interrupted`` and exit status 130, not a traceback of the import."""

from __future__ import annotations

from lpac_physics.interrupts import interrupted_exit, is_interrupt


def main() -> int:
    try:
        from lpac_physics.cli import main as run_command
    except BaseException as err:
        if is_interrupt(err):
            return interrupted_exit()
        raise
    return run_command()
