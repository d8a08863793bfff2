"""Communication graphs: builders, the leader-reachability check, fixed-degree arrays.

The leader is node 0; drone slot k (1..N) is node k and array row k-1. Links
are undirected (i hears j iff j hears i); the consensus weights are the link
weights normalised per drone, a_ij = w_ij / Σ_j w_ij; pinning weights b_i link
drones to the leader. Neighbour sums use fixed-degree index arrays ``nbr`` (N, K)
padded with zero weights, so the hot path has no Python loop over drones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree

from shared.control.types import FleetState, NeighbourInputs, Reference, pin_denominator
from shared.errors import TopologyError
from shared.frames import F64
from shared.show.model import (
    CompleteTopology,
    EdgesTopology,
    KnnTopology,
    TreeTopology,
)

__all__ = ["FleetNeighbourInputs", "Graph", "build_graph", "graph_from_edges"]

I64 = NDArray[np.int64]


@dataclass(frozen=True)
class Graph:
    """Drone-to-drone adjacency as fixed-degree arrays, plus leader pinning."""

    n: int
    nbr: I64  # (N, K) neighbour rows (padding points at the drone itself, weight 0)
    weight: F64  # (N, K) a_ij
    pin: F64  # (N,) b_i
    edges: I64  # (E, 2) each undirected drone-drone edge once, rows i < j

    @property
    def degree(self) -> F64:
        """d_i = Σ_j a_ij (N,)."""
        d: F64 = self.weight.sum(axis=1)
        return d

    @property
    def matrix(self) -> Any:
        """The weights a_ij as a sparse (N, N) CSR matrix (built once): ``matrix @ x`` is
        Σ_k a_ik x[nbr[i, k]] for x (N, 3), summed over k in order."""
        m = self.__dict__.get("_matrix")
        if m is None:
            n, k = self.nbr.shape
            m = csr_matrix(
                (self.weight.ravel(), self.nbr.ravel(), np.arange(0, n * k + 1, k)), shape=(n, n)
            )
            object.__setattr__(self, "_matrix", m)
        return m

    @property
    def consensus_matrix(self) -> Any:
        """a_ij / (d_i + b_i) as a sparse (N, N) CSR matrix (built once): the weights of
        :meth:`NeighbourInputs.consensus_term` for the whole fleet."""
        m = self.__dict__.get("_consensus")
        if m is None:
            n, k = self.nbr.shape
            w = self.weight / pin_denominator(self.weight, self.pin)[:, None]
            m = csr_matrix((w.ravel(), self.nbr.ravel(), np.arange(0, n * k + 1, k)), shape=(n, n))
            object.__setattr__(self, "_consensus", m)
        return m

    def fleet_inputs(self, pos: F64, vel: F64, ref_pos: F64, ref_vel: F64) -> FleetNeighbourInputs:
        """Like :meth:`inputs`, from (N, 3) arrays, without gathering (N, K, 3) copies."""
        return FleetNeighbourInputs(self, pos, vel, ref_pos, ref_vel)

    def inputs(self, state: FleetState, ref: Reference) -> NeighbourInputs:
        """Neighbour data when the whole fleet is simulated together (rehearsal)."""
        return NeighbourInputs(
            pos=state.pos[self.nbr],
            vel=state.vel[self.nbr],
            ref_pos=ref.pos[self.nbr],
            ref_vel=ref.vel[self.nbr],
            weight=self.weight,
            pin=self.pin,
        )


_GATHERED = ("pos", "vel", "ref_pos", "ref_vel")


class FleetNeighbourInputs(NeighbourInputs):
    """:class:`NeighbourInputs` of a fleet simulated together (the rehearsal's hot path).

    The consensus sums are one sparse product each on the (N, 3) arrays; the
    (N, K, 3) fields are gathered only when something reads them.
    """

    def __init__(self, graph: Graph, pos: F64, vel: F64, ref_pos: F64, ref_vel: F64) -> None:
        object.__setattr__(self, "weight", graph.weight)
        object.__setattr__(self, "pin", graph.pin)
        object.__setattr__(self, "_graph", graph)
        object.__setattr__(self, "_src", (pos, vel, ref_pos, ref_vel))

    def __getattr__(self, name: str) -> F64:
        if name in _GATHERED:
            src: F64 = self.__dict__["_src"][_GATHERED.index(name)]
            out: F64 = src.take(self.__dict__["_graph"].nbr, axis=0)
            object.__setattr__(self, name, out)
            return out
        raise AttributeError(name)

    def offset_sums(self) -> tuple[F64, F64]:
        m = self.__dict__["_graph"].matrix
        pos, vel, ref_pos, ref_vel = self.__dict__["_src"]
        e: F64 = m @ (pos - ref_pos)
        f: F64 = m @ (vel - ref_vel)
        return e, f

    def consensus_term(self, k1: float | F64) -> F64:
        pos, vel, ref_pos, ref_vel = self.__dict__["_src"]
        q = pos - ref_pos
        q *= k1
        q += vel
        q -= ref_vel
        out: F64 = self.__dict__["_graph"].consensus_matrix @ q
        return out


def graph_from_edges(n: int, edges: list[tuple[int, int, float]]) -> Graph:
    """Build from undirected edges between nodes 0..n (0 = leader); checks reachability."""
    pin = np.zeros(n)
    rows: list[list[int]] = [[] for _ in range(n)]
    wts: list[list[float]] = [[] for _ in range(n)]
    seen: dict[tuple[int, int], float] = {}
    for a, b, w in edges:
        if a == b:
            continue
        if a == 0 or b == 0:
            pin[max(a, b) - 1] = max(pin[max(a, b) - 1], w)
            continue
        key = (min(a, b) - 1, max(a, b) - 1)
        seen[key] = max(seen.get(key, 0.0), w)
    for (i, j), w in seen.items():
        rows[i].append(j)
        wts[i].append(w)
        rows[j].append(i)
        wts[j].append(w)
    k = max((len(r) for r in rows), default=0)
    k = max(k, 1)
    nbr = np.tile(np.arange(n)[:, None], (1, k)).astype(np.int64)
    weight = np.zeros((n, k))
    for i in range(n):
        m = len(rows[i])
        if m:
            nbr[i, :m] = rows[i]
            weight[i, :m] = wts[i]
    # Row-normalise: each drone averages its neighbours (a_ij = w_ij / Σ_j w_ij), so a
    # pin weight of 1 keeps the leader's pull comparable to the neighbours' whatever
    # the degree; without it a well-connected drone drifts with a lagging crowd.
    deg = weight.sum(axis=1, keepdims=True)
    weight = np.divide(weight, deg, out=np.zeros_like(weight), where=deg > 0)
    e = np.array(sorted(seen), dtype=np.int64).reshape(-1, 2)
    g = Graph(n=n, nbr=nbr, weight=weight, pin=pin, edges=e)
    _check_reachable(g)
    return g


def _check_reachable(g: Graph) -> None:
    n = g.n
    if not np.any(g.pin > 0):
        raise TopologyError(
            "no drone is pinned to the leader", where="topology.pinned", why="pin at least one"
        )
    src = np.concatenate([g.edges[:, 0] + 1, np.zeros(int((g.pin > 0).sum()), dtype=np.int64)])
    dst = np.concatenate([g.edges[:, 1] + 1, np.flatnonzero(g.pin > 0) + 1])
    adj = coo_matrix((np.ones(len(src)), (src, dst)), shape=(n + 1, n + 1))
    _, labels = connected_components(adj, directed=False)
    unreachable = np.flatnonzero(labels[1:] != labels[0]) + 1
    if unreachable.size:
        shown = ", ".join(str(s) for s in unreachable[:10])
        more = f" and {unreachable.size - 10} more" if unreachable.size > 10 else ""
        raise TopologyError(
            f"drone slots {shown}{more} are not reachable from the leader",
            where="topology",
            why="every connected group of drones needs a path to node 0 (pin one of them)",
        )


def _pinned(spec: str | list[int] | None, homes: F64, leader0: F64) -> list[int]:
    n = homes.shape[0]
    if spec is None:
        return []
    if spec == "all":
        return list(range(1, n + 1))
    if spec == "nearest":
        return [int(np.argmin(np.linalg.norm(homes - leader0, axis=1))) + 1]
    return [int(s) for s in spec]


def build_graph(
    spec: KnnTopology | TreeTopology | CompleteTopology | EdgesTopology,
    homes: F64,
    leader0: F64,
) -> Graph:
    """Build the graph a show asks for from the homes (N, 3) and the leader at t = 0."""
    n = homes.shape[0]
    edges: list[tuple[int, int, float]] = []
    if isinstance(spec, KnnTopology):
        k = min(spec.k, n - 1)
        if k > 0:
            _, idx = cKDTree(homes).query(homes, k=k + 1)
            idx = np.asarray(idx).reshape(n, k + 1)
            for i in range(n):
                edges.extend((i + 1, int(j) + 1, 1.0) for j in idx[i, 1:] if j != i)
    elif isinstance(spec, TreeTopology):
        if n > 1:
            # MST of a k-nearest-neighbour distance graph: O(N log N), and the
            # Euclidean MST is contained in it for any reasonable k.
            kk = min(12, n - 1)
            dist, idx = cKDTree(homes).query(homes, k=kk + 1)
            rows = np.repeat(np.arange(n), kk)
            cols = np.asarray(idx)[:, 1:].ravel()
            d = np.maximum(np.asarray(dist)[:, 1:].ravel(), 1e-9)
            mst = minimum_spanning_tree(coo_matrix((d, (rows, cols)), shape=(n, n))).tocoo()
            edges.extend(
                (int(a) + 1, int(b) + 1, 1.0) for a, b in zip(mst.row, mst.col, strict=True)
            )
    elif isinstance(spec, CompleteTopology):
        edges.extend((i, j, 1.0) for i in range(1, n + 1) for j in range(i + 1, n + 1))
    else:
        edges.extend((a, b, float(w)) for a, b, w in spec.edges)
    edges.extend((0, p, 1.0) for p in _pinned(spec.pinned, homes, leader0))
    return graph_from_edges(n, edges)
