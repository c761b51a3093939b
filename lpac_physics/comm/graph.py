"""The communication graph: robots within range of each other, as CSR adjacency."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lpac_physics import _kernels


@dataclass(frozen=True)
class Graph:
    """Graph on N nodes in CSR form: the neighbours of i are ``idx[ptr[i]:ptr[i+1]]`` (sorted).
    No self loops. Undirected (both directions stored) as ``disk_graph`` and ``from_adjacency``
    build it; an ``Inbox``'s ``heard`` graph is directed (row i: the robots i heard)."""

    ptr: np.ndarray
    idx: np.ndarray

    @property
    def num_nodes(self) -> int:
        return len(self.ptr) - 1

    @property
    def num_edges(self) -> int:
        return len(self.idx) // 2

    def degrees(self) -> np.ndarray:
        return np.diff(self.ptr)

    def neighbours(self, i: int) -> np.ndarray:
        return self.idx[self.ptr[i] : self.ptr[i + 1]]

    def edges(self) -> np.ndarray:
        """Directed edge list (E2, 2) of (i, j): both directions of every undirected edge."""
        src = np.repeat(np.arange(self.num_nodes), self.degrees())
        return np.stack([src, self.idx], axis=1)

    @classmethod
    def from_adjacency(cls, adjacency: np.ndarray) -> Graph:
        """The graph of a symmetric (N, N) 0/1 matrix (its diagonal ignored)."""
        a = np.asarray(adjacency, dtype=bool).copy()
        if a.ndim != 2 or a.shape[0] != a.shape[1] or not (a == a.T).all():
            raise ValueError(f"adjacency must be a symmetric square matrix, got {a.shape}")
        np.fill_diagonal(a, False)
        ptr = np.concatenate([[0], np.cumsum(a.sum(axis=1))]).astype(np.int64)
        return cls(ptr, np.nonzero(a)[1].astype(np.int64))

    def without(self, silent: np.ndarray) -> Graph:
        """The graph with every edge at a ``silent`` node (N,) bool removed (nodes kept)."""
        silent = np.asarray(silent, dtype=bool)
        if not silent.any():
            return self
        src = np.repeat(np.arange(self.num_nodes), self.degrees())
        keep = ~silent[src] & ~silent[self.idx]
        counts = np.bincount(src[keep], minlength=self.num_nodes)
        return Graph(np.concatenate([[0], np.cumsum(counts)]).astype(np.int64), self.idx[keep])

    def adjacency(self) -> np.ndarray:
        """Dense (N, N) 0/1 adjacency matrix."""
        a = np.zeros((self.num_nodes, self.num_nodes))
        e = self.edges()
        a[e[:, 0], e[:, 1]] = 1.0
        return a


def disk_graph(positions_m: np.ndarray, range_m: float) -> Graph:
    """Edge (i, j) when |p_i - p_j| <= range_m (the paper's communication model)."""
    p = np.asarray(positions_m, dtype=np.float64)
    ptr, idx = _kernels.neighbours_within(
        np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1]), float(range_m)
    )
    return Graph(ptr, idx)
