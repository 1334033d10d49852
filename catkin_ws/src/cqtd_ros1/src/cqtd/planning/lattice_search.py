"""The inner loops of ``astar``, compiled by numba: weighted A* over the flat lattice states
(``lattice_astar``) and the heuristic's goal distances (``goal_distances``).

``AStarPlanner`` (``planning.astar``) builds the lattice, the move table, the start vertices
and the heuristic's parts; ``lattice_astar`` runs the search over them and returns the chain
of (state, move) to the goal. It expands the states the plain-Python search of revision
977404d expanded, in the same order, and returns the same chain. That search pushed
(f, g, state, previous state, move) tuples onto ``heapq`` and skipped closed states when
popped; a state's newest entry has the least g (it is pushed only when g drops) and so, with
f = g + h(state), is popped before its older ones, which are then skipped. So its expansions
are: repeatedly, the open state whose newest (f, g, state) is least. This search keeps only
that entry per open state (a binary heap with decrease-key, ordered by (f, g, state): Python's
tuple order, where the state already decides), records the newest entry's parent when it is
pushed, and reads the clock every ``CLOCK_EVERY`` expansions as before.

State s = ((b * 2 + m) * ny + jy) * nx + jx (yaw bin b, formation m, lattice cell jy, jx).
"""

import math
from dataclasses import dataclass
from typing import Callable, Iterable, List, Optional, Set, Tuple

import numba
import numpy as np

#: Expansions between reads of the planner's clock (the deadline test), as before.
CLOCK_EVERY = 256
#: Kernel return codes: goal found, heap empty, clock to read, heap room wanted.
_FOUND, _EXHAUSTED, _CLOCK, _ROOM = 0, 1, 2, 3
#: Counter slots of the kernel's ``ctr`` array.
_SIZE, _EXPANSIONS, _GOAL, _PENDING = 0, 1, 2, 3
#: Free heap slots the kernel wants before it expands a state (one push per move at most).
_HEADROOM = 64


class SearchStopped(Exception):
    """The search ended without reaching the goal after ``expansions`` expansions."""

    def __init__(self, expansions: int):
        super().__init__(expansions)
        self.expansions = expansions


class SearchTimeout(SearchStopped):
    """The clock passed the deadline (read when the count was ``expansions``)."""


class SearchExhausted(SearchStopped):
    """The heap ran empty: no path on the lattice."""


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class LatticeProblem:
    """One task's search over a lattice C-space (arrays are read, never written).

    Attributes:
        valid: bool [B * 2 * ny * nx]: vertex valid (``LatticeCSpace.valid`` flattened).
        turnable: bool [B * ny * nx] (``LatticeCSpace.turnable`` flattened).
        costs: float64 [B, 2, M], s: each move's edge cost from each yaw bin and formation.
        moves: int64 [M, 4]: (dx, dy, yaw-bin change, quarter turns) of each move.
        dist: float64 [ny, nx], m: the goal distance over the free projection (inf: cut off).
        heading_cost: float64 [B], s: the heuristic's yaw term of each bin (0 if no goal yaw).
        goal_cell: bool [ny, nx]: within the goal tolerance of the goal xy.
        goal_bin: bool [B]: within the goal yaw tolerance (all True if no goal yaw).
        vmax: m/s, the heuristic's speed; length_weight: s/m; weight: heuristic inflation.
        has_yaw: add ``heading_cost`` to the heuristic.
    """

    valid: np.ndarray
    turnable: np.ndarray
    costs: np.ndarray
    moves: np.ndarray
    dist: np.ndarray
    heading_cost: np.ndarray
    goal_cell: np.ndarray
    goal_bin: np.ndarray
    vmax: float
    length_weight: float
    weight: float
    has_yaw: bool


@numba.njit(cache=True, nogil=True)
def _less(f1, g1, s1, f2, g2, s2):
    """(f1, g1, s1) < (f2, g2, s2) as Python compares tuples."""
    if f1 != f2:
        return f1 < f2
    if g1 != g2:
        return g1 < g2
    return s1 < s2


@numba.njit(cache=True, nogil=True)
def _sift_up(hf, hg, hs, pos, i, f, g, s):
    """Place entry (f, g, s) at slot i or above (its key dropped or it is new)."""
    while i > 0:
        up = (i - 1) >> 1
        if not _less(f, g, s, hf[up], hg[up], hs[up]):
            break
        hf[i] = hf[up]
        hg[i] = hg[up]
        hs[i] = hs[up]
        pos[hs[i]] = i
        i = up
    hf[i] = f
    hg[i] = g
    hs[i] = s
    pos[s] = i


@numba.njit(cache=True, nogil=True)
def _push(hf, hg, hs, pos, n, f, g, s):
    """Insert state s (not in the heap of n entries; room checked by the caller), or lower
    its key when it is in; returns the new size."""
    i = pos[s]
    if i >= 0:
        _sift_up(hf, hg, hs, pos, i, f, g, s)
        return n
    _sift_up(hf, hg, hs, pos, n, f, g, s)
    return n + 1


@numba.njit(cache=True, nogil=True)
def _pop(hf, hg, hs, pos, n):
    """Remove the root of the heap of n > 0 entries (the caller has read it); returns n - 1."""
    pos[hs[0]] = -1
    n -= 1
    if n == 0:
        return 0
    f, g, s = hf[n], hg[n], hs[n]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= n:
            break
        r = c + 1
        if r < n and _less(hf[r], hg[r], hs[r], hf[c], hg[c], hs[c]):
            c = r
        if not _less(hf[c], hg[c], hs[c], f, g, s):
            break
        hf[i] = hf[c]
        hg[i] = hg[c]
        hs[i] = hs[c]
        pos[hs[i]] = i
        i = c
    hf[i] = f
    hg[i] = g
    hs[i] = s
    pos[s] = i
    return n


@numba.njit(cache=True, nogil=True)
def _heuristic(dist, heading_cost, vmax, lw, w, has_yaw, b, jy, jx):
    d = dist[jy, jx]
    v = d / vmax + lw * d
    if has_yaw:
        v += heading_cost[b]
    return w * v


@numba.njit(cache=True, nogil=True)
def _search(turnable, costs, moves, dist, heading_cost, goal_cell, goal_bin, vmax, lw,
            w, has_yaw, ny, nx, blocked, g, avail, parent, parent_move, hf, hg, hs, pos, ctr,
            stride):
    """Run the search until it finds the goal, exhausts the heap, needs heap room, or
    reaches an expansion count that is a multiple of ``stride`` (the caller reads its clock).
    State lives in the arrays; ``ctr[_PENDING]`` holds a popped state whose goal test and
    expansion are still to do when the kernel returns for room or for the clock. ``avail``
    [state] is 1 where the state is valid and not closed (one read per move)."""
    B = costs.shape[0]
    n_moves = moves.shape[0]
    cap = hf.shape[0]
    n = ctr[_SIZE]
    exp = ctr[_EXPANSIONS]
    n_blocked = blocked.shape[0]
    while True:
        if ctr[_PENDING] >= 0:
            s = ctr[_PENDING]
            ctr[_PENDING] = -1
        else:
            if n == 0:
                ctr[_SIZE] = n
                ctr[_EXPANSIONS] = exp
                return _EXHAUSTED
            s = hs[0]
            n = _pop(hf, hg, hs, pos, n)
            avail[s] = 0
            exp += 1
            if exp % stride == 0:
                ctr[_PENDING] = s
                ctr[_SIZE] = n
                ctr[_EXPANSIONS] = exp
                return _CLOCK
        if n + _HEADROOM > cap:
            ctr[_PENDING] = s
            ctr[_SIZE] = n
            ctr[_EXPANSIONS] = exp
            return _ROOM
        gs = g[s]
        rest = s % (ny * nx)
        bm = s // (ny * nx)
        jy = rest // nx
        jx = rest % nx
        b = bm // 2
        m = bm % 2
        if goal_cell[jy, jx] and goal_bin[b]:
            ctr[_SIZE] = n
            ctr[_EXPANSIONS] = exp
            ctr[_GOAL] = s
            return _FOUND
        for k in range(n_moves):
            njx = jx + moves[k, 0]
            njy = jy + moves[k, 1]
            if njx < 0 or njx >= nx or njy < 0 or njy >= ny:
                continue
            nb = b + moves[k, 2]
            if nb < 0:
                nb += B
            elif nb >= B:
                nb -= B
            q = moves[k, 3]
            nm = m
            if q != 0:
                nm = 1 - m
                if not turnable[(b * ny + jy) * nx + jx]:
                    continue
            ns = ((nb * 2 + nm) * ny + njy) * nx + njx
            if not avail[ns]:
                continue
            if n_blocked > 0:
                key = s * n_moves + k
                i = np.searchsorted(blocked, key)
                if i < n_blocked and blocked[i] == key:
                    continue
            gn = gs + costs[b, m, k]
            if gn < g[ns] and dist[njy, njx] < math.inf:
                g[ns] = gn
                parent[ns] = s
                parent_move[ns] = k
                n = _push(hf, hg, hs, pos, n,
                          gn + _heuristic(dist, heading_cost, vmax, lw, w, has_yaw, nb, njy,
                                          njx),
                          gn, ns)


class SearchWorkspace:
    """The per-state arrays of the search, kept between searches over lattices of the same
    size (allocating and faulting in ~30 MB per search cost more than the search itself on
    easy tasks). ``g`` and ``avail`` are reset per search; ``pos`` (heap slot, -1 when out)
    is left all -1 by each search; a parent is written with each lower g, so only states
    reached in this search have theirs read."""

    def __init__(self):
        self.n_states = -1
        self.heap = self._heap(1 << 14)

    @staticmethod
    def _heap(cap: int):
        return np.empty(cap), np.empty(cap), np.empty(cap, np.int64)

    def grow(self) -> None:
        self.heap = tuple(np.concatenate([a, np.empty_like(a)]) for a in self.heap)

    def reset(self, valid: np.ndarray) -> None:
        """Ready for a search over a lattice whose flat validity is ``valid`` (bool)."""
        n_states = valid.shape[0]
        if n_states >= 1 << 31:
            raise ValueError("lattice of %d states: more than int32 indices hold" % n_states)
        if n_states != self.n_states:
            self.n_states = n_states
            self.g = np.full(n_states, np.inf)
            self.avail = np.zeros(n_states, np.uint8)
            self.parent = np.empty(n_states, np.int32)
            self.parent_move = np.empty(n_states, np.int8)
            self.pos = np.full(n_states, -1, np.int32)
        else:
            self.g.fill(np.inf)
        np.copyto(self.avail, valid.view(np.uint8))


def lattice_astar(problem: LatticeProblem, starts: Iterable[Tuple[int, float]],
                  blocked: Set[Tuple[int, int]], clock: Callable[[], float], deadline: float,
                  expansions: int = 0, stride: int = CLOCK_EVERY,
                  workspace: Optional[SearchWorkspace] = None
                  ) -> Tuple[List[Tuple[int, int]], int]:
    """Weighted A* from ``starts`` ((state, cost) pairs) to a state in the goal cell and bin.

    Args:
        blocked: (state, move index) edges the search must not take.
        clock, deadline: the search stops when ``clock() > deadline`` at an expansion count
            that is a multiple of ``stride`` (the plain-Python search read it every
            CLOCK_EVERY).
        expansions: the count carried over from earlier searches of the same task.
        workspace: arrays to reuse (one search at a time per workspace); None = new ones.

    Returns:
        (chain, expansions): the chain of (state, move into it; -1 for the first state) from
        a start to the goal, and the expansion count after this search.

    Raises:
        SearchTimeout: the deadline passed. SearchExhausted: the heap ran empty (no path).
    """
    p = problem
    ny, nx = p.dist.shape
    n_moves = p.moves.shape[0]
    ws = workspace or SearchWorkspace()
    ws.reset(p.valid)
    g, avail, parent, parent_move, pos = ws.g, ws.avail, ws.parent, ws.parent_move, ws.pos
    blocked_keys = np.array(sorted(s * n_moves + k for s, k in blocked), dtype=np.int64)
    n = 0
    ctr = np.array([0, expansions, -1, -1], dtype=np.int64)
    try:
        for s, c in starts:
            rest = s % (ny * nx)
            b = (s // (ny * nx)) // 2
            g[s] = c
            parent[s] = -1
            parent_move[s] = -1
            f = c + _heuristic(p.dist, p.heading_cost, p.vmax, p.length_weight, p.weight,
                               p.has_yaw, b, rest // nx, rest % nx)
            if n + _HEADROOM >= len(ws.heap[0]):
                ws.grow()
            n = _push(*ws.heap, pos, n, f, c, s)
            ctr[_SIZE] = n
        while True:
            code = _search(p.turnable, p.costs, p.moves, p.dist, p.heading_cost,
                           p.goal_cell, p.goal_bin, float(p.vmax), float(p.length_weight),
                           float(p.weight), bool(p.has_yaw), ny, nx, blocked_keys, g, avail,
                           parent, parent_move, *ws.heap, pos, ctr, stride)
            if code == _FOUND:
                break
            if code == _EXHAUSTED:
                raise SearchExhausted(int(ctr[_EXPANSIONS]))
            if code == _ROOM:
                ws.grow()
            elif clock() > deadline:
                raise SearchTimeout(int(ctr[_EXPANSIONS]))
    finally:
        pos[ws.heap[2][:int(ctr[_SIZE])]] = -1     # leave pos all -1 for the next search
    chain = [(int(ctr[_GOAL]), -1)]
    while parent[chain[-1][0]] >= 0:
        s = chain[-1][0]
        chain[-1] = (s, int(parent_move[s]))
        chain.append((int(parent[s]), -1))
    return chain[::-1], int(ctr[_EXPANSIONS])


@numba.njit(cache=True, nogil=True)
def _dijkstra(free, goal, steps, weights):
    """Multi-source Dijkstra on the lattice cells (see ``goal_distances``)."""
    ny, nx = free.shape
    dist = np.full((ny, nx), np.inf)
    done = np.zeros((ny, nx), np.uint8)
    cap = 1024
    hd = np.empty(cap)
    hc = np.empty(cap, np.int64)
    n = 0
    for iy in range(ny):
        for ix in range(nx):
            if goal[iy, ix]:
                dist[iy, ix] = 0.0
                if n == cap:
                    hd = np.concatenate((hd, np.empty(cap)))
                    hc = np.concatenate((hc, np.empty(cap, np.int64)))
                    cap *= 2
                n = _push_cell(hd, hc, n, 0.0, iy * nx + ix)
    while n > 0:
        d = hd[0]
        c = hc[0]
        n = _pop_cell(hd, hc, n)
        iy = c // nx
        ix = c % nx
        if done[iy, ix]:
            continue
        done[iy, ix] = 1
        for t in range(steps.shape[0]):
            jx = ix + steps[t, 0]
            jy = iy + steps[t, 1]
            if jx < 0 or jx >= nx or jy < 0 or jy >= ny or not free[jy, jx] or done[jy, jx]:
                continue
            nd = d + weights[t]
            if nd < dist[jy, jx]:
                dist[jy, jx] = nd
                if n == cap:
                    hd = np.concatenate((hd, np.empty(cap)))
                    hc = np.concatenate((hc, np.empty(cap, np.int64)))
                    cap *= 2
                n = _push_cell(hd, hc, n, nd, jy * nx + jx)
    return dist


@numba.njit(cache=True, nogil=True)
def _push_cell(hd, hc, n, d, c):
    i = n
    while i > 0:
        up = (i - 1) >> 1
        if not (d < hd[up] or (d == hd[up] and c < hc[up])):
            break
        hd[i] = hd[up]
        hc[i] = hc[up]
        i = up
    hd[i] = d
    hc[i] = c
    return n + 1


@numba.njit(cache=True, nogil=True)
def _pop_cell(hd, hc, n):
    n -= 1
    if n == 0:
        return 0
    d, c = hd[n], hc[n]
    i = 0
    while True:
        k = 2 * i + 1
        if k >= n:
            break
        if k + 1 < n and (hd[k + 1] < hd[k] or (hd[k + 1] == hd[k] and hc[k + 1] < hc[k])):
            k += 1
        if not (hd[k] < d or (hd[k] == d and hc[k] < c)):
            break
        hd[i] = hd[k]
        hc[i] = hc[k]
        i = k
    hd[i] = d
    hc[i] = c
    return n


def goal_distances(free: np.ndarray, goal: np.ndarray, steps: np.ndarray,
                   weights: np.ndarray) -> np.ndarray:
    """Shortest path lengths [ny, nx] (m) from the ``goal`` cells over the ``free`` cells.

    Args:
        free, goal: bool [ny, nx]; goal cells are free.
        steps: int64 [T, 2], the (dx, dy) cell moves; weights: float64 [T], their lengths, m.

    An edge joins two free cells one step apart; a cell the goal cannot reach gets inf. Any
    correct Dijkstra returns the same floats here (each distance is the least, over paths,
    of the sums taken from the goal outward, and adding a positive weight is monotone), so
    this equals what ``scipy.sparse.csgraph.dijkstra`` returned on the same graph.
    """
    return _dijkstra(np.ascontiguousarray(free), np.ascontiguousarray(goal),
                     np.ascontiguousarray(steps, dtype=np.int64),
                     np.ascontiguousarray(weights, dtype=np.float64))
