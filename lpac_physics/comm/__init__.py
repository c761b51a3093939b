"""Communication graph between robots."""

from lpac_physics.comm.graph import Graph, disk_graph

__all__ = ["Graph", "disk_graph"]
