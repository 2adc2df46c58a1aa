"""Regularised maps: one label for every patch, from a Markov random field over the grid.

The labels ``x_p`` in ``0 .. K-1`` of the patches minimise

    E(x) = sum_p U_p(x_p) + sum_{p~q} w_pq V(x_p, x_q)

over the 4-connected (optionally 8-connected) patch grid. ``U_p(k) = -log P_p(k)`` is the
negative log posterior of the raw map (nats), flat (0 for every k) where the patch was not
estimated so that its neighbours fill it, plus ``-log pi_k`` where a label prior ``pi`` is
given (the raw posterior is that of a uniform prior over the bank); ``V`` (K, K) is a cost
of a change of label (Potts, or truncated linear in the rank within a family, see
:func:`pairwise_matrix`); ``w_pq`` is the smoothness times a weight in [0, 1] that is lower
across an image edge (see :func:`grid_weights`).

Two minimisers, :func:`minimise_energy`:

- ``"trws"`` (the default): sequential tree-reweighted message passing (TRW-S, Kolmogorov
  2006) in numpy. The raster order of TRW-S is run one anti-diagonal of the grid at a time
  (patches on one anti-diagonal are not neighbours, so their updates commute): one pass costs
  ``rows + cols`` vectorised steps. The labels of its last iteration are polished by moves
  of whole segments to another label and a few sweeps of iterated conditional modes, none of
  which raises E. Besides the labels it gives approximate min-marginals, the node beliefs,
  whose softmax is the regularised posterior.
- ``"expansion"``: alpha-expansion graph cuts (Boykov, Veksler and Zabih 2001) through
  PyMaxflow, an optional dependency (GPL-3, ``pip install blurmap[mrf]``).
"""

import dataclasses
import functools
import numbers
import time
from typing import NamedTuple

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from .eight_bit import regularize_defaults
from .posterior import no_blur_prior, refined_value
from .selection import label_fields

DEFAULT_SMOOTHNESS = 4.0
"""Weight of a full change of label between two neighbouring patches, in nats of the
calibrated log posterior. Chosen by the sweep of ``benchmarks/maps.py`` (c) over weights of 1
to 32 nats and steps of 1, 2 and 3 times each scene's own, on coded-aperture depth stripes,
Gaussian defocus stripes and 1-D motion: 4 has the least worst ratio of its error to that of
each case's best weight (1.41; 8 nats 1.69, 2 nats 1.89, 16 nats 1.84)."""
DEFAULT_TRUNCATION = 3
"""Rank difference within a family at which the linear pairwise cost stops growing."""
DEFAULT_ITERATIONS = 5
"""TRW-S iterations (a forward and a backward pass each); twice as many for a Potts cost,
whose messages take a third of the time."""
SEGMENT_ROUNDS = 2
"""Rounds of moves of whole segments after TRW-S (fewer where one moves nothing); the
first does most of the good."""
POLISH_SWEEPS = 1
"""Sweeps of iterated conditional modes after them."""
SOLVERS = ("auto", "trws", "expansion")
PAIRWISE_KINDS = ("potts", "linear")
CONNECTIVITIES = (4, 8)
DEFAULT_CONNECTIVITY = 4

# Offsets (rows, cols) to the neighbours that come later in the raster order; the first two
# are those of the 4-connected grid.
_FORWARD_OFFSETS = ((0, 1), (1, 0), (1, 1), (1, -1))
_MAX_UNARY = -np.log(np.finfo(np.float64).tiny)  # -log of the least positive posterior


class Solution(NamedTuple):
    """What :func:`minimise_energy` returns."""

    labels: np.ndarray
    """Label of each patch, (rows, cols) int."""
    marginals: np.ndarray | None
    """Approximate marginals (K, rows, cols) (TRW-S), or None (graph cuts)."""
    energy: float
    """``E(labels)``."""
    iterations: int
    """TRW-S iterations or expansion cycles run."""


# -- the terms of the energy -------------------------------------------------------------------

def pairwise_matrix(bank, kind="linear", *, truncation=DEFAULT_TRUNCATION):
    """The cost ``V`` (K, K) of neighbouring patches labelled with two PSFs of ``bank``.

    Parameters
    ----------
    bank : PSFBank
    kind : {"linear", "potts"}
        ``"potts"``: 1 for any change of label. ``"linear"``: within a family (see
        :meth:`PSFBank.family_ranks`), ``min(|r_i - r_j|, truncation) / truncation`` of the
        ranks ``r`` by value, so one step costs ``1 / truncation`` and a jump of
        ``truncation`` ranks or more costs 1; a change of family (horizontal to vertical
        motion, motion to no blur) costs 1, more than any step within a family.
    truncation : int, optional
        At least 1.

    Returns
    -------
    ndarray, (K, K)
        Symmetric, zero on the diagonal, at most 1: a metric, as alpha-expansion needs.

    Examples
    --------
    >>> from blurmap import PSFBank
    >>> bank = PSFBank.motion([1, 2, 3, 4]) + PSFBank.motion([2], angle=90)
    >>> pairwise_matrix(bank, truncation=2)[0].tolist()
    [0.0, 0.5, 1.0, 1.0, 1.0]
    """
    if kind not in PAIRWISE_KINDS:
        raise ValueError(f"pairwise must be one of {', '.join(PAIRWISE_KINDS)} or a (K, K) "
                         f"array, got {kind!r}")
    if (isinstance(truncation, (bool, np.bool_)) or not isinstance(truncation, numbers.Integral)
            or truncation < 1):
        raise ValueError(f"truncation must be an integer of at least 1, got {truncation!r}")
    k = len(bank)
    if kind == "potts":
        return 1.0 - np.eye(k)
    family, rank = bank.family_ranks()
    steps = np.minimum(np.abs(rank[:, None] - rank[None, :]), truncation) / truncation
    return np.where(family[:, None] == family[None, :], steps, 1.0)


def unary_from_posterior(posterior, *, where=None):
    """``U = -log posterior`` (nats), 0 for every label where a patch has no posterior.

    Parameters
    ----------
    posterior : ndarray, (K, rows, cols)
        Probabilities; NaN where the patch was not scored.
    where : ndarray of bool, (rows, cols), optional
        Patches whose posterior to use (default: every one without NaN); elsewhere the unary
        is flat, so that the neighbours decide.

    Examples
    --------
    >>> posterior = np.array([[[0.5, np.nan]], [[0.5, np.nan]]])
    >>> unary_from_posterior(posterior)[:, 0].round(3).tolist()
    [[0.693, 0.0], [0.693, 0.0]]
    """
    posterior = np.asarray(posterior, dtype=np.float64)
    known = ~np.isnan(posterior).any(axis=0)
    if where is not None:
        known &= where
    with np.errstate(divide="ignore"):
        unary = np.minimum(0.0 - np.log(np.where(known, posterior, 1.0)), _MAX_UNARY)
    return unary


def grid_weights(grid, *, image=None, connectivity=4):
    """Weights in [0, 1] of the edges of the patch grid, lower across an image edge.

    Parameters
    ----------
    grid : PatchGrid
    image : ndarray, ``grid.image_shape``, optional
        The image of the map. Without it every edge between neighbouring patches weighs 1.
    connectivity : {4, 8}
        Diagonal edges (8) weigh ``1 / sqrt(2)`` before the contrast factor.

    Returns
    -------
    ndarray, (2 or 4, rows, cols)
        ``weights[k, r, c]``: the edge between patch ``(r, c)`` and its neighbour at offset
        ``(0, 1)``, ``(1, 0)`` (then ``(1, 1)``, ``(1, -1)``); 0 where there is none.

    Notes
    -----
    The contrast factor is ``exp(-g^2 / (2 <g^2>))`` (Boykov and Jolly 2001), where ``g`` is
    the difference between the mean brightness of the two patches and ``<g^2>`` its mean
    square over the edges of the grid. A patch mean does not change with the blur (a PSF
    sums to 1) and averages the texture out, so ``g`` is large where the patches lie on
    the two sides of a boundary between objects of different brightness, not inside
    texture or between two blurs of one surface.

    Examples
    --------
    >>> from blurmap import PatchGrid
    >>> image = np.repeat([[0.0, 0.0, 1.0, 1.0]], 2, axis=0)
    >>> weights = grid_weights(PatchGrid.for_image(image.shape, (2, 1)), image=image)
    >>> weights[0].round(2).tolist()
    [[1.0, 0.22, 1.0, 0.0]]
    """
    weights = uniform_weights(grid.shape, connectivity=connectivity)
    offsets = _FORWARD_OFFSETS[:len(weights)]
    if image is None:
        return weights
    means = grid.windows(image).mean(axis=(2, 3))
    gaps = np.stack([_neighbour_difference(means, o) for o in offsets])
    edges = weights > 0
    mean_square = np.mean(gaps[edges] ** 2) if edges.any() else 0.0
    if mean_square > 0:
        weights *= np.exp(-gaps ** 2 / (2 * mean_square))
    return np.where(edges, weights, 0.0)


def uniform_weights(shape, *, connectivity=4):
    """Weights of the edges of a grid of ``shape``: 1 (``1 / sqrt(2)`` on diagonals), 0 where
    there is no neighbour; laid out as :func:`grid_weights`.

    Examples
    --------
    >>> uniform_weights((2, 2)).tolist()  # to the right, then down
    [[[1.0, 0.0], [1.0, 0.0]], [[1.0, 1.0], [0.0, 0.0]]]
    """
    if connectivity not in CONNECTIVITIES:
        raise ValueError(f"connectivity must be 4 or 8, got {connectivity!r}")
    return np.stack([_has_neighbour(shape, o) / np.hypot(*o)
                     for o in _FORWARD_OFFSETS[:connectivity // 2]])


def energy(labels, unary, pairwise, weights):
    """``E(x) = sum_p U_p(x_p) + sum_{p~q} w_pq V(x_p, x_q)`` of a labelling.

    Parameters
    ----------
    labels : ndarray of int, (rows, cols)
    unary : ndarray, (K, rows, cols)
    pairwise : ndarray, (K, K)
    weights : ndarray, (2 or 4, rows, cols)
        As :func:`grid_weights` (times the smoothness).

    Examples
    --------
    >>> unary = np.array([[[0.0, 1.0]], [[1.0, 0.0]]])
    >>> weights = np.array([[[0.5, 0.0]], [[0.0, 0.0]]])
    >>> float(energy(np.array([[0, 1]]), unary, 1 - np.eye(2), weights))
    0.5
    """
    labels = np.asarray(labels)
    total = np.take_along_axis(unary, labels[None], axis=0).sum()
    for k, offset in enumerate(_FORWARD_OFFSETS[:len(weights)]):
        here, there = _pair_slices(labels.shape, offset)
        total += (weights[k][here] * pairwise[labels[here], labels[there]]).sum()
    return float(total)


# -- minimisers --------------------------------------------------------------------------------

def minimise_energy(unary, pairwise, weights, *, solver="auto", iterations=None):
    """Labels of least energy ``E(x)`` (approximately) on the patch grid.

    Parameters
    ----------
    unary : ndarray, (K, rows, cols)
        Finite costs (nats).
    pairwise : ndarray, (K, K)
        Symmetric, non-negative, zero on the diagonal; alpha-expansion also needs a metric
        (the triangle inequality), otherwise its moves are truncated to submodular ones and
        may stop early.
    weights : ndarray, (2 or 4, rows, cols)
        Non-negative edge weights, as :func:`grid_weights` times the smoothness; 2 for the
        4-connected grid, 4 for the 8-connected one.
    solver : {"auto", "trws", "expansion"}
        ``"auto"`` is ``"trws"``, which needs numpy only, so that results do not depend on
        what is installed.
    iterations : int, optional
        TRW-S iterations (default ``DEFAULT_ITERATIONS``, twice that for a Potts cost) or
        expansion cycles (default: until a cycle lowers the energy no more).

    Returns
    -------
    Solution
        ``labels``, ``marginals`` (TRW-S: the softmax of the negative node beliefs,
        approximate min-marginals; expansion: None), ``energy``, ``iterations``.

    Raises
    ------
    ImportError
        ``solver="expansion"`` without PyMaxflow.

    Examples
    --------
    >>> unary = np.array([[[0.0, 2.0, 0.0]], [[1.0, 0.0, 1.0]]])
    >>> weights = np.stack([np.array([[1.5, 1.5, 0.0]]), np.zeros((1, 3))])
    >>> minimise_energy(unary, 1 - np.eye(2), weights).labels.tolist()
    [[0, 0, 0]]
    """
    unary = np.asarray(unary, dtype=np.float64)
    pairwise = np.asarray(pairwise, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    _check_problem(unary, pairwise, weights)
    solver = _check_solver(solver)
    _check_iterations(iterations)
    if solver == "expansion":
        return _alpha_expansion(unary, pairwise, weights, max_cycles=iterations)
    if iterations is None:
        potts = np.all(pairwise[~np.eye(len(pairwise), dtype=bool)] == pairwise.max())
        iterations = 2 * DEFAULT_ITERATIONS if potts else DEFAULT_ITERATIONS
    return _trws(unary, pairwise, weights, iterations=iterations)


def _trws(unary, pairwise, weights, *, iterations):
    """TRW-S in raster order, run one wavefront of mutually independent patches at a time.

    The patches are stored wavefront after wavefront (:class:`_Wavefronts`), labels first,
    so that each step reads and writes contiguous blocks. ``messages[k, :, p]`` goes into
    patch ``p`` from its neighbour at ``offsets[k]``; the first ``F`` offsets point to later
    patches, the next ``F`` are their opposites. One iteration is a forward and a backward
    pass; the passes of the last iteration also label the patches (Kolmogorov's rule: a
    patch takes the label of least unary, messages from the side not yet labelled and
    pairwise costs to the neighbours labelled), and the better labelling is kept, then
    polished by :func:`_move_segments` and :func:`_icm`.
    """
    n_labels, rows, cols = unary.shape
    n_forward = len(weights)
    fronts = _wavefronts(rows, cols, n_forward)
    flat_unary = unary.reshape(n_labels, -1)[:, fronts.order]
    edge = fronts.edge_weights(weights)
    linked = edge > 0
    # gamma_p = 1 / max(neighbours before, neighbours after): each chain through p gets its share
    gamma = 1.0 / np.maximum(np.maximum(linked[:n_forward].sum(0), linked[n_forward:].sum(0)),
                             1)
    minimum_over = _MinConvolution(pairwise, edge)
    messages = np.zeros((2 * n_forward, n_labels, fronts.size))
    labels = np.zeros(fronts.size + 1, dtype=np.int64)  # the last: a neighbour that is not
    forward, backward = slice(0, n_forward), slice(n_forward, 2 * n_forward)

    def send(belief, block, outgoing, links):
        reduced = gamma[block] * belief - messages[outgoing, :, block]
        reduced -= reduced.min(axis=1, keepdims=True)  # then the message's least value is 0
        sent = minimum_over(reduced, outgoing, block)
        for j, source, target, incoming in links:
            messages[incoming, :, target] = sent[j, :, source]

    def choose(block, from_messages, neighbours, side):
        by_labels = pairwise[:, labels[neighbours]]  # (K, F, n)
        by_labels *= edge[side, block]
        labels[block] = np.argmin(from_messages + by_labels.sum(axis=1), axis=0)

    def run(steps, outgoing, other, label):
        for step in steps:
            block = step.block
            if label:  # messages from the patches ahead (those the pass sends to)
                from_ahead = flat_unary[:, block] + messages[outgoing, :, block].sum(axis=0)
                choose(block, from_ahead, *((step.earlier, backward) if outgoing == forward
                                            else (step.later, forward)))
                belief = from_ahead + messages[other, :, block].sum(axis=0)
            else:
                belief = flat_unary[:, block] + messages[:, :, block].sum(axis=0)
            send(belief, block, outgoing,
                 step.to_later if outgoing == forward else step.to_earlier)

    best_energy, best_labels = np.inf, None
    for done in range(1, iterations + 1):
        last = done == iterations
        for steps, outgoing, other in ((fronts.steps, forward, backward),
                                       (fronts.steps[::-1], backward, forward)):
            run(steps, outgoing, other, last)
            if last:
                grid_labels = labels[fronts.position].reshape(rows, cols)
                value = energy(grid_labels, unary, pairwise, weights)
                if value < best_energy:
                    best_energy, best_labels = value, grid_labels
    best_labels = _move_segments(best_labels, unary, pairwise, weights, rounds=SEGMENT_ROUNDS)
    best_labels = _icm(best_labels, unary, pairwise, weights, POLISH_SWEEPS)
    best_energy = energy(best_labels, unary, pairwise, weights)
    beliefs = (flat_unary + messages.sum(axis=0))[:, fronts.position]
    return Solution(best_labels, _softmax_of_negative(beliefs.reshape(n_labels, rows, cols)),
                    best_energy, iterations)


@dataclasses.dataclass(frozen=True)
class _Step:
    """One wavefront: its block of the stored order, and its links to each neighbour.

    ``to_later`` and ``to_earlier``, per direction ``j`` where there are neighbours:
    ``(j, source, target, k)``, ``source`` the patches of the wavefront (a slice relative to
    the block) that have that neighbour, ``target`` the neighbours (a slice of the stored
    order) and ``k`` the slot of the messages they receive. ``earlier`` and ``later``, for
    the labels: the stored positions (F, n) of the neighbours in each direction, the
    position after the last where there is none.
    """

    block: slice
    to_later: tuple
    to_earlier: tuple
    earlier: np.ndarray
    later: np.ndarray


@functools.lru_cache(maxsize=8)
def _wavefronts(rows, cols, n_forward):
    return _Wavefronts(rows, cols, n_forward)


class _Wavefronts:
    """The patches with ``a * r + c = d``, for each ``d``: no two are neighbours.

    ``a = 1`` on the 4-connected grid, 2 on the 8-connected one (where the neighbour at
    (1, -1) must come later too). Patches are stored by ``d``, then by row, so a wavefront is
    a block of that order, and the neighbours of its patches at one offset are a block of
    another wavefront.
    """

    def __init__(self, rows, cols, n_forward):
        self.shape = (rows, cols)
        self.size = rows * cols
        self.offsets = _FORWARD_OFFSETS[:n_forward]
        a = 2 if n_forward > 2 else 1
        r, c = np.divmod(np.arange(rows * cols), cols)
        key = a * r + c
        self.order = np.lexsort((r, key))  # stored position -> flat grid index
        self.position = np.argsort(self.order)  # flat grid index -> stored position
        starts = np.searchsorted(key[self.order], np.arange(a * (rows - 1) + cols + 1))
        first_row = r[self.order[starts[:-1]]]
        n_fronts = len(starts) - 1
        all_offsets = [*self.offsets, *((-dr, -dc) for dr, dc in self.offsets)]
        steps = []
        for d in range(n_fronts):
            links = []
            for dr, dc in all_offsets:
                e = d + a * dr + dc
                if not 0 <= e < n_fronts:
                    links.append(None)
                    continue
                size_d, size_e = starts[d + 1] - starts[d], starts[e + 1] - starts[e]
                low = max(first_row[d], first_row[e] - dr)
                high = min(first_row[d] + size_d, first_row[e] + size_e - dr)
                if low >= high:
                    links.append(None)
                    continue
                source = slice(low - first_row[d], high - first_row[d])
                target = slice(starts[e] + low + dr - first_row[e],
                               starts[e] + high + dr - first_row[e])
                links.append((source, target))
            steps.append(self._step(slice(starts[d], starts[d + 1]), links, n_forward))
        self.steps = tuple(steps)

    def _step(self, block, links, n_forward):
        to_later = tuple((j, *link, n_forward + j) for j, link in
                         enumerate(links[:n_forward]) if link is not None)
        to_earlier = tuple((j, *link, j) for j, link in enumerate(links[n_forward:])
                           if link is not None)

        def neighbours(side):
            index = np.full((n_forward, block.stop - block.start), self.size)
            for j, link in enumerate(side):
                if link is not None:
                    index[j, link[0]] = np.arange(link[1].start, link[1].stop)
            return index
        return _Step(block, to_later, to_earlier, neighbours(links[n_forward:]),
                     neighbours(links[:n_forward]))

    def edge_weights(self, weights):
        """(2F, P) in the stored order: the weight of the edge to each neighbour, 0 if none."""
        rows, cols = self.shape
        edge = np.zeros((2 * len(self.offsets), rows, cols))
        for k, offset in enumerate(self.offsets):
            here, there = _pair_slices(self.shape, offset)
            edge[k][here] = weights[k][here]
            edge[len(self.offsets) + k][there] = weights[k][here]
        return edge.reshape(len(edge), -1)[:, self.order]

class _MinConvolution:
    """Messages ``min_i h[:, i] + w V(i, j)`` over a block: ``h`` (F, K, n) with a least
    value of 0 per message, ``w`` the weights of the block's edges in F directions.

    With ``c`` the largest cost, a message is ``min(h_j, w c, min over the near pairs i of
    h_i + w V(i, j))``, the near pairs being those of cost under ``c``: none for Potts, a
    band of ranks for the truncated linear cost, so that it costs a few operations per label
    instead of K. ``w V`` of the near pairs is computed once for all passes where it takes
    little memory.
    """

    _MAX_CACHED_BYTES = 2 ** 26

    def __init__(self, pairwise, edge):
        n_labels = len(pairwise)
        self.pairwise, self.edge = pairwise, edge
        self.far = edge * (pairwise.max() if n_labels > 1 else 0.0)
        near = [np.flatnonzero((pairwise[:, j] < pairwise.max()) & (np.arange(n_labels) != j))
                for j in range(n_labels)]
        self.width = max(len(n) for n in near)
        self.dense = self.width > n_labels // 2
        # band b: the b-th near label of each j (j itself, at no cost, where j has fewer)
        index = np.array([[n[b] if b < len(n) else j for j, n in enumerate(near)]
                          for b in range(self.width)], dtype=np.int64).reshape(-1, n_labels)
        self.gathered = index.ravel()
        self.cost = np.take_along_axis(pairwise, index, axis=0)[:, :, None]  # (B, K, 1)
        self.weighted = None
        if not self.dense and edge.size * self.cost.size * 8 <= self._MAX_CACHED_BYTES:
            self.weighted = edge[:, None, None, :] * self.cost  # (2F, B, K, P)

    def __call__(self, h, slots, block):
        w = self.edge[slots, None, block]
        if self.dense:
            return (h[:, :, None, :] + w[:, :, None, :] * self.pairwise[None, :, :, None]
                    ).min(axis=1)
        out = np.minimum(h, self.far[slots, None, block])
        if self.width:
            bands = h[:, self.gathered].reshape(h.shape[0], self.width, *h.shape[1:])
            bands += (w[:, None] * self.cost if self.weighted is None
                      else self.weighted[slots, :, :, block])
            np.minimum(out, bands.min(axis=1), out=out)
        return out


def _alpha_expansion(unary, pairwise, weights, *, max_cycles=None):
    """Alpha-expansion by graph cuts, each move a max-flow through PyMaxflow.

    A move lets every patch keep its label or take ``alpha``. With ``y_p = 1`` for "take
    alpha", an edge of current labels ``(a, b)`` costs ``A, B, C, D = w V(a, b), w V(a,
    alpha), w V(alpha, b), 0`` for ``y = (0, 0), (0, 1), (1, 0), (1, 1)``, that is
    ``A + (C - A) y_p - C y_q + (B + C - A) (1 - y_p) y_q``: an edge p -> q of capacity
    ``B + C - A`` (non-negative for a metric; clipped at 0 otherwise) and terminal edges
    for the rest (Kolmogorov and Zabih 2004).
    """
    try:
        import maxflow
    except ImportError:
        raise ImportError("solver='expansion' needs PyMaxflow: pip install blurmap[mrf]") \
            from None
    n_labels, rows, cols = unary.shape
    flat_unary = unary.reshape(n_labels, -1).T
    first, second, weight = _edge_list(weights, (rows, cols))
    labels = np.argmin(flat_unary, axis=1)
    current = energy(labels.reshape(rows, cols), unary, pairwise, weights)
    cycles = 0
    while max_cycles is None or cycles < max_cycles:
        cycles += 1
        improved = False
        for alpha in range(n_labels):
            a, b = labels[first], labels[second]
            keep = weight * pairwise[a, b]
            to_first = weight * pairwise[a, alpha]  # B: p keeps a, q takes alpha
            to_second = weight * pairwise[alpha, b]  # C: p takes alpha, q keeps b
            # cost of y_p = 1 minus cost of y_p = 0, per patch
            switch = flat_unary[:, alpha] - flat_unary[np.arange(len(labels)), labels]
            switch += np.bincount(first, to_second - keep, minlength=len(labels))
            switch -= np.bincount(second, to_second, minlength=len(labels))
            graph = maxflow.GraphFloat(len(labels), len(first))
            nodes = graph.add_grid_nodes(len(labels))
            graph.add_edges(first, second, np.maximum(to_first + to_second - keep, 0),
                            np.zeros(len(first)))
            graph.add_grid_tedges(nodes, np.maximum(switch, 0), np.maximum(-switch, 0))
            graph.maxflow()
            moved = np.where(graph.get_grid_segments(nodes), alpha, labels)
            value = energy(moved.reshape(rows, cols), unary, pairwise, weights)
            if value < current - 1e-12 * max(1.0, abs(current)):
                labels, current, improved = moved, value, True
        if not improved:
            break
    return Solution(labels.reshape(rows, cols), None, current, cycles)


def _edge_list(weights, shape):
    """The edges of positive weight as flat indices (first, second) and their weights."""
    index = np.arange(shape[0] * shape[1]).reshape(shape)
    firsts, seconds, values = [], [], []
    for k, offset in enumerate(_FORWARD_OFFSETS[:len(weights)]):
        here, there = _pair_slices(shape, offset)
        keep = weights[k][here] > 0
        firsts.append(index[here][keep])
        seconds.append(index[there][keep])
        values.append(weights[k][here][keep])
    return np.concatenate(firsts), np.concatenate(seconds), np.concatenate(values)


def conditional_posterior(labels, unary, pairwise, weights):
    """``P(x_p = k | the labels of its neighbours)``, (K, rows, cols): softmax of the local
    energy ``U_p(k) + sum_q w_pq V(k, x_q)``.

    The posterior of a graph cut's labels, which gives no marginals: at a labelling that
    no single change improves (as alpha-expansion's), its mode is the label itself.

    Examples
    --------
    >>> unary = np.zeros((2, 1, 2))
    >>> weights = np.stack([np.array([[1.0, 0.0]]), np.zeros((1, 2))])
    >>> conditional_posterior(np.array([[0, 0]]), unary, 1 - np.eye(2), weights)[0].round(3)
    array([[0.731, 0.731]])
    """
    return _softmax_of_negative(_local_energies(labels, unary, pairwise, weights))


def _move_segments(labels, unary, pairwise, weights, *, rounds):
    """Moves of whole segments (connected patches of one label) to the label that lowers E
    most; neighbouring segments interact, so each round moves an independent set of them,
    the largest gains first. Never worse.

    Where a strong smoothness makes TRW-S slow, its labels after a few iterations differ
    from the optimum by whole regions more than by their outlines.
    """
    n_labels, rows, cols = unary.shape
    first, second, weight = _edge_list(weights, (rows, cols))
    flat_unary = unary.reshape(n_labels, -1)
    for _ in range(rounds):
        flat = labels.ravel()
        same = flat[first] == flat[second]
        graph = sparse.coo_matrix((np.ones(same.sum()), (first[same], second[same])),
                                  shape=(flat.size, flat.size))
        count, segment = csgraph.connected_components(graph, directed=False)
        # cost of each segment under each label: its unaries and the edges that leave it
        cost = np.stack([np.bincount(segment, flat_unary[k], count) for k in range(n_labels)])
        cross = ~same
        a, b, w = segment[first[cross]], segment[second[cross]], weight[cross]
        for k in range(n_labels):
            cost[k] += np.bincount(a, w * pairwise[k, flat[second[cross]]], count)
            cost[k] += np.bincount(b, w * pairwise[k, flat[first[cross]]], count)
        label_of = np.zeros(count, dtype=np.int64)
        label_of[segment] = flat
        best = np.argmin(cost, axis=0)
        index = np.arange(count)
        gain = cost[label_of, index] - cost[best, index]
        movers = np.flatnonzero(gain > 1e-12 * np.abs(cost).max())
        if not len(movers):
            break
        touching = sparse.coo_matrix((np.ones(len(a)), (a, b)), shape=(count, count)).tocsr()
        touching = touching + touching.T
        blocked = np.zeros(count, dtype=bool)
        for s in movers[np.argsort(-gain[movers], kind="stable")]:
            if not blocked[s]:
                label_of[s] = best[s]
                blocked[s] = True
                blocked[touching.indices[touching.indptr[s]:touching.indptr[s + 1]]] = True
        labels = label_of[segment].reshape(rows, cols)
    return labels


def _local_energies(labels, unary, pairwise, weights):
    """``U_p(k) + sum_q w_pq V(k, x_q)`` for every patch and label, (K, rows, cols)."""
    local = np.array(unary, dtype=np.float64)
    for k, offset in enumerate(_FORWARD_OFFSETS[:len(weights)]):
        here, there = _pair_slices(labels.shape, offset)
        w = weights[k][here]
        local[(slice(None), *here)] += w * pairwise[:, labels[there]]
        local[(slice(None), *there)] += w * pairwise[:, labels[here]]
    return local


def _icm(labels, unary, pairwise, weights, sweeps):
    """Iterated conditional modes, one colour of a checkerboard at a time: never worse."""
    r, c = np.indices(labels.shape)
    colours = ((r + c) % 2 == 0, (r + c) % 2 == 1) if len(weights) == 2 else \
        tuple((r % 2 == i) & (c % 2 == j) for i in (0, 1) for j in (0, 1))
    for _ in range(sweeps):
        before = labels
        for colour in colours:
            local = _local_energies(labels, unary, pairwise, weights)
            best = np.argmin(local, axis=0)
            better = np.take_along_axis(local, best[None], 0)[0] < np.take_along_axis(
                local, labels[None], 0)[0]  # not on ties, so that the sweeps end
            labels = np.where(colour & better, best, labels)
        if np.array_equal(before, labels):
            break
    return labels


def _softmax_of_negative(costs):
    shifted = np.exp(-(costs - costs.min(axis=0, keepdims=True)))
    return shifted / shifted.sum(axis=0, keepdims=True)


# -- the grid's geometry -----------------------------------------------------------------------

def _pair_slices(shape, offset):
    """Slices of the patches ``p`` that have a neighbour ``q = p + offset``, and of those
    ``q``: ``x[here]`` and ``x[there]`` line the pairs up."""
    here, there = [], []
    for n, d in zip(shape, offset, strict=True):
        here.append(slice(max(0, -d), n - max(0, d)))
        there.append(slice(max(0, d), n - max(0, -d)))
    return tuple(here), tuple(there)


def _has_neighbour(shape, offset):
    out = np.zeros(shape)
    out[_pair_slices(shape, offset)[0]] = 1.0
    return out


def _neighbour_difference(values, offset):
    out = np.zeros(values.shape)
    here, there = _pair_slices(values.shape, offset)
    out[here] = np.abs(values[here] - values[there])
    return out


# -- the regularised map -----------------------------------------------------------------------

def regularize(bmap, *, smoothness=None, pairwise=None, image=None, solver="auto",
               connectivity=None, iterations=None, label_prior=None):
    """A complete map from a raw one: every patch labelled, neighbouring patches agreeing.

    Minimises ``E(x) = sum_p -log P_p(x_p) + smoothness * sum_{p~q} w_pq V(x_p, x_q)`` over
    the patch grid (see the module's notes), where ``P_p`` is the map's posterior.

    Parameters
    ----------
    bmap : BlurMap
        A raw map, from :func:`blurmap.identify` or :func:`blurmap.select`.
    smoothness : float, optional
        Cost, in nats of the log posterior, of a full change of label between two
        neighbouring patches (``V = 1``); 0 keeps the raw labels. Default
        ``DEFAULT_SMOOTHNESS``, and for the map of an 8-bit image (``bmap.settings``) with a
        Gaussian or disk bank :data:`blurmap.eight_bit.PHOTO_SMOOTHNESS` (8 nats: measured
        on real photographs).
    pairwise : {"linear", "potts"} or array_like (K, K), optional
        The cost ``V`` of a change of label, see :func:`pairwise_matrix`: default
        ``"linear"`` where the values of every family of the bank are distinct (so that they
        order it), else ``"potts"``. An array must be symmetric, non-negative and zero on the
        diagonal.
    image : array_like, optional
        The image of the map (``bmap.image_shape``): boundaries between patches of different
        mean brightness become cheaper (see :func:`grid_weights`).
    solver : {"auto", "trws", "expansion"}, optional
        ``"auto"`` is ``"trws"`` (numpy only); ``"expansion"`` needs PyMaxflow.
    connectivity : {4, 8}, optional
        The neighbours of a patch: default ``DEFAULT_CONNECTIVITY`` (4), and 8 for the map
        of an 8-bit image with a Gaussian or disk bank
        (:data:`blurmap.eight_bit.PHOTO_CONNECTIVITY`).
    iterations : int, optional
        TRW-S iterations (default ``DEFAULT_ITERATIONS``, twice that for a Potts cost) or
        expansion cycles (default: until one lowers the energy no more). TRW-S converges more
        slowly under a strong smoothness: at 8 times the default it ends some 3 % above the
        graph cut's energy after the default iterations, 1.3 % after 20 (at the default, 0.4
        % and 0.02 %; see ``benchmarks/results/solvers.md``).
    label_prior : float, array_like (K,) or (K, rows, cols), optional
        The prior probability of each PSF, instead of the raw posterior's uniform one:
        positive weights (normalised here over the PSFs), the same on every patch or one
        set per patch of the grid; or one number ``p`` in (0, 1), the prior of the bank's
        no-blur PSF on every patch (:func:`blurmap.posterior.no_blur_prior`).
        ``p = 0.5`` ("a patch is as likely sharp as blurred") keeps static regions of a
        motion scene static where their own texture is as well explained by a short motion
        (``benchmarks/prior.py``).

    Returns
    -------
    BlurMap
        A new map, every patch labelled: ``label``, ``value`` (``bank.values[label]``),
        ``value_refined`` (the posterior mean of the value within the label's family, as
        in a raw map, under the regularised ``posterior``),
        ``posterior`` (TRW-S: its approximate marginals; expansion: the posterior of each
        patch given its neighbours' labels, see :func:`conditional_posterior`),
        ``confidence`` (the posterior of the label), ``alpha``, ``noise_sigma`` and
        ``alpha_at_edge`` from the scores of the label (NaN, False where the patch was not
        scored), and ``regularization``: the settings and the energy reached.

    Raises
    ------
    TypeError
        A smoothness that is not a number.
    ValueError
        A negative or non-finite smoothness, a pairwise array of the wrong shape or not
        symmetric, negative or non-zero on its diagonal, an image of the wrong shape, an
        unknown solver or connectivity, iterations that are not a positive integer, a label
        prior of the wrong size or not positive, or a no-blur prior for a bank without one.
    ImportError
        ``solver="expansion"`` without PyMaxflow.

    Notes
    -----
    The unary term of a patch is ``-log P_p`` where the raw map estimated it (``bmap.label
    >= 0``) and 0 for every label elsewhere (not scored, or left out by the mask): such
    patches take the labels their neighbours make cheapest. On the ambiguous patches
    (``bmap.ambiguous``: one dominant orientation, see :mod:`blurmap.aperture`) the posterior
    is that of their profile, weaker evidence than a whole patch's and flat among the PSFs
    the profile cannot tell apart, so that the neighbours choose among those.
    ``regularization`` records
    ``smoothness``, ``pairwise`` (``"linear"``, ``"potts"`` or ``"array"``), ``solver``
    (``"trws"`` or ``"expansion"``), ``energy`` (``E`` of the labels), ``contrast`` (whether
    ``image`` was given), ``connectivity``, ``iterations`` (TRW-S iterations or expansion
    cycles) and ``label_prior`` (the K probabilities, ``"per patch"``, or None for the
    uniform prior);
    ``timings["regularize_s"]`` the seconds it took.

    The TRW-S marginals are approximate: the softmax of the negative node beliefs, which on a
    tree would be the exact min-marginals of ``E``. The graph cut gives no marginals; its
    posterior is that of each patch given its neighbours' labels, which peaks at the label.

    References
    ----------
    V. Kolmogorov, "Convergent tree-reweighted message passing for energy minimization",
    IEEE TPAMI 28(10), 2006. Y. Boykov, O. Veksler and R. Zabih, "Fast approximate energy
    minimization via graph cuts", IEEE TPAMI 23(11), 2001. Y. Boykov and M.-P. Jolly,
    "Interactive graph cuts for optimal boundary and region segmentation", ICCV 2001.

    Examples
    --------
    >>> from blurmap import PSFBank, identify
    >>> image = np.random.default_rng(0).random((12, 60))
    >>> bmap = identify(image, PSFBank.motion([1, 2, 3]), patch=(1, 20), cache=False)
    >>> smooth = regularize(bmap)
    >>> bool((smooth.label >= 0).all()), smooth.regularization["solver"]
    (True, 'trws')
    """
    started = time.perf_counter()
    problem = energy_problem(bmap, smoothness=smoothness, pairwise=pairwise, image=image,
                             solver=solver, connectivity=connectivity, iterations=iterations,
                             label_prior=label_prior)
    solution = problem.solve(problem.unary)
    return problem.labelled_map(solution, started=started)


_REFINEMENT_TIMINGS = ("outlines_s",)  # of an earlier refinement, not of this map


class EnergyProblem(NamedTuple):
    """The terms of a map's energy, as :func:`regularize` builds them, and how it solves
    them: what a refinement of the labels (:mod:`blurmap.outlines`) builds on.

    Examples
    --------
    >>> from blurmap import PSFBank, identify
    >>> image = np.random.default_rng(0).random((12, 60))
    >>> bmap = identify(image, PSFBank.motion([1, 2, 3]), patch=(1, 20), cache=False)
    >>> problem = energy_problem(bmap)
    >>> solution = problem.solve(problem.unary)
    >>> smooth = problem.labelled_map(solution, started=0.0)
    >>> bool(np.array_equal(smooth.label, regularize(bmap).label))
    True
    """

    bmap: object
    """The raw map (a BlurMap)."""
    unary: np.ndarray
    """``U`` (K, rows, cols): ``-log`` of the raw posterior times the label prior."""
    pairwise: np.ndarray
    """``V`` (K, K)."""
    weights: np.ndarray
    """The smoothness times the edge weights (:func:`grid_weights`)."""
    solver: str
    iterations: int | None
    record: dict
    """The settings for ``regularization``; ``energy`` and ``iterations`` are the solution's,
    None until :meth:`labelled_map`."""

    def solve(self, unary):
        """The :class:`Solution` for ``unary`` (this problem's or a changed one)."""
        return minimise_energy(unary, self.pairwise, self.weights, solver=self.solver,
                               iterations=self.iterations)

    def labelled_map(self, solution, *, unary=None, started, **record):
        """The regularised BlurMap of ``solution`` (of ``unary``, default this problem's),
        with ``record`` added to its ``regularization`` and the seconds since ``started``."""
        unary = self.unary if unary is None else unary
        posterior = solution.marginals
        if posterior is None:
            posterior = conditional_posterior(solution.labels, unary, self.pairwise,
                                              self.weights)
        record = {**self.record, "energy": solution.energy,
                  "iterations": solution.iterations, **record}
        timings = {key: value for key, value in self.bmap.timings.items()
                   if key not in _REFINEMENT_TIMINGS}
        timings["regularize_s"] = time.perf_counter() - started
        return dataclasses.replace(
            self.bmap, **_fields_of_labels(self.bmap, solution.labels, posterior),
            timings=timings, regularization=record)


def energy_problem(bmap, *, smoothness=None, pairwise=None, image=None, solver="auto",
                   connectivity=None, iterations=None, label_prior=None):
    """The :class:`EnergyProblem` of :func:`regularize` (same options, same checks).

    Parameters
    ----------
    bmap : BlurMap
    smoothness, pairwise, image, solver, connectivity, iterations, label_prior
        As in :func:`regularize`.

    Returns
    -------
    EnergyProblem
        Of ``bmap.raw()``: its ``unary`` (the label prior included), ``pairwise`` and
        ``weights``, the solver's settings and the ``regularization`` record's.

    Raises
    ------
    ValueError, TypeError
        As :func:`regularize`.

    Examples
    --------
    >>> from blurmap import PSFBank, identify
    >>> image = np.random.default_rng(0).random((12, 60))
    >>> bmap = identify(image, PSFBank.motion([1, 2, 3]), patch=(1, 20), cache=False)
    >>> problem = energy_problem(bmap, label_prior=0.5)
    >>> problem.unary.shape, problem.record["label_prior"]
    ((3, 12, 3), [0.5, 0.25, 0.25])
    """
    photo_smoothness, photo_connectivity = regularize_defaults(bmap)
    smoothness = _check_smoothness(photo_smoothness if smoothness is None else smoothness)
    solver = _check_solver(solver)
    if connectivity is None:
        connectivity = photo_connectivity or DEFAULT_CONNECTIVITY
    if connectivity not in CONNECTIVITIES:
        raise ValueError(f"connectivity must be 4 or 8, got {connectivity!r}")
    _check_iterations(iterations)
    prior = _check_label_prior(label_prior, bmap.bank, bmap.grid.shape)
    cost_matrix, pairwise_name = _pairwise_for(bmap.bank, pairwise)
    image = None if image is None else _check_image(image, bmap.grid)

    bmap = bmap.raw()  # a regularised map again: from its raw labels, not its marginals
    unary = unary_from_posterior(bmap.posterior, where=bmap.estimated)
    if prior is not None:
        unary = unary - np.log(prior if prior.ndim == 3 else prior[:, None, None])
    weights = smoothness * grid_weights(bmap.grid, image=image, connectivity=connectivity)
    record = {"smoothness": smoothness, "pairwise": pairwise_name,
              "solver": "expansion" if solver == "expansion" else "trws",
              "energy": None, "contrast": image is not None, "connectivity": connectivity,
              "iterations": None, "label_prior": label_prior_record(prior)}
    return EnergyProblem(bmap, unary, cost_matrix, weights, solver, iterations, record)


def label_prior_record(prior):
    """A checked label prior (:func:`_check_label_prior`) as ``regularization`` records it:
    the K probabilities, "per patch", or None for the uniform one."""
    if prior is None:
        return None
    return prior.tolist() if prior.ndim == 1 else "per patch"


def _check_label_prior(label_prior, bank, grid_shape):
    """The label prior as K probabilities summing to 1 (per patch: (K, rows, cols)), or
    None for the uniform one."""
    if label_prior is None:
        return None
    if isinstance(label_prior, (bool, np.bool_)):
        raise TypeError(f"label_prior must be a number or an array of K numbers, got "
                        f"{label_prior!r}")
    if isinstance(label_prior, numbers.Real):
        return no_blur_prior(bank, label_prior)
    try:
        prior = np.asarray(label_prior, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError("label_prior must be a number or an array of K numbers, got "
                        f"{type(label_prior).__name__}") from None
    if prior.shape not in ((len(bank),), (len(bank), *grid_shape)):
        raise ValueError(f"label_prior of shape {prior.shape} for a bank of {len(bank)} PSFs "
                         f"on a grid of {grid_shape}: need ({len(bank)},) or "
                         f"({len(bank)}, {grid_shape[0]}, {grid_shape[1]})")
    if not np.all(np.isfinite(prior)) or np.any(prior <= 0):
        raise ValueError("label_prior must hold finite positive weights")
    return prior / prior.sum(axis=0)


def _fields_of_labels(bmap, labels, posterior):
    fields = label_fields(bmap.scores, bmap.bank, labels, labelled=np.ones(labels.shape, bool))
    # the posterior mean within the label's family, as in a raw map, under the regularised
    # posterior: on depth stripes it halves the RMSE left by the bank values of the labels
    return {**fields, "confidence": np.take_along_axis(posterior, labels[None], axis=0)[0],
            "posterior": posterior,
            "value_refined": refined_value(posterior, labels, bmap.bank)}


# -- checks at the door ------------------------------------------------------------------------

def _check_smoothness(smoothness):
    if smoothness is None:
        return DEFAULT_SMOOTHNESS
    if isinstance(smoothness, (bool, np.bool_)) or not isinstance(smoothness, numbers.Real):
        raise TypeError(f"smoothness must be a number, got {smoothness!r}")
    smoothness = float(smoothness)
    if not np.isfinite(smoothness) or smoothness < 0:
        raise ValueError(f"smoothness must be a finite number >= 0, got {smoothness}")
    return smoothness


def _check_iterations(iterations):
    if iterations is not None and (isinstance(iterations, (bool, np.bool_)) or not isinstance(
            iterations, numbers.Integral) or iterations < 1):
        raise ValueError(f"iterations must be a positive integer, got {iterations!r}")


def _check_solver(solver):
    if not isinstance(solver, str) or solver not in SOLVERS:
        raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    return "trws" if solver == "auto" else solver


def _pairwise_for(bank, pairwise):
    """The (K, K) cost of the bank and its name for the record."""
    if pairwise is None:
        pairwise = "linear" if _ordered_families(bank) else "potts"
    if isinstance(pairwise, str):
        return pairwise_matrix(bank, pairwise), pairwise
    try:
        matrix = np.asarray(pairwise, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"pairwise must be one of {', '.join(PAIRWISE_KINDS)} or a (K, K) "
                        f"array of numbers, got {type(pairwise).__name__}") from None
    k = len(bank)
    if matrix.shape != (k, k):
        raise ValueError(f"pairwise of shape {matrix.shape} for a bank of {k} PSFs: need "
                         f"({k}, {k})")
    _check_cost_matrix(matrix)
    return matrix, "array"


def _check_cost_matrix(matrix):
    if not np.all(np.isfinite(matrix)):
        raise ValueError("pairwise must be finite")
    if np.any(matrix < 0):
        raise ValueError("pairwise must be non-negative")
    if np.any(np.diag(matrix) != 0):
        raise ValueError("pairwise must be zero on its diagonal (no cost for equal labels)")
    if not np.allclose(matrix, matrix.T, rtol=1e-12, atol=0):
        raise ValueError("pairwise must be symmetric")


def _ordered_families(bank):
    family = np.asarray([bank.families.index(f) for f in bank.families])
    return all(len(np.unique(bank.values[family == f])) == np.count_nonzero(family == f)
               for f in np.unique(family))


def _check_image(image, grid):
    if isinstance(image, (str, bytes)):
        raise TypeError(f"image must be an array, got {type(image).__name__}")
    try:
        image = np.asarray(image, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError("image must be an array of numbers") from None
    if image.shape != tuple(grid.image_shape):
        raise ValueError(f"image of shape {image.shape} is not the map's image "
                         f"{tuple(grid.image_shape)}")
    if not np.all(np.isfinite(image)):
        raise ValueError("image has NaN or infinite pixels")
    return image


def _check_problem(unary, pairwise, weights):
    if unary.ndim != 3 or unary.shape[0] < 1 or 0 in unary.shape:
        raise ValueError(f"unary must be (K, rows, cols), got shape {unary.shape}")
    if not np.all(np.isfinite(unary)):
        raise ValueError("unary must be finite")
    k = unary.shape[0]
    if pairwise.shape != (k, k):
        raise ValueError(f"pairwise of shape {pairwise.shape} for {k} labels: need ({k}, {k})")
    _check_cost_matrix(pairwise)
    if weights.shape not in ((2, *unary.shape[1:]), (4, *unary.shape[1:])):
        raise ValueError(f"weights of shape {weights.shape}: need (2 or 4, "
                         f"{unary.shape[1]}, {unary.shape[2]})")
    if not np.all(np.isfinite(weights)) or np.any(weights < 0):
        raise ValueError("weights must be finite and non-negative")
