"""NSGA-II (Deb et al. 2002), hand-vectorised, on any box-bounded problem with a vectorised ``evaluate``.

Fast non-dominated sorting, crowding distance, crowded binary tournament, bounded simulated binary crossover
and polynomial mutation with pymoo's defaults (SBX eta 15, probability 0.9, 0.5 per variable; PM eta 20,
probability 1 / n_var per variable), duplicate replacement, elitist survival of the best half of parents +
offspring. :func:`pymoo_minimize` solves the same problem with pymoo's NSGA2 (the tests' oracle). Nothing
here knows the robot: the leveling problem is :class:`wheelleg.baselines.leveling.LevelingProblem`.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class BoxProblem(Protocol):
    """A multi-objective problem over a box: ``evaluate`` maps a population (n, n_var) to objectives (n, n_obj),
    all minimised."""

    lower_m: np.ndarray
    upper_m: np.ndarray
    n_obj: int

    def evaluate(self, x: np.ndarray) -> np.ndarray: ...


def dominance_matrix(F: np.ndarray) -> np.ndarray:
    """``dom[i, j]``: row i of F (n, m) Pareto-dominates row j (no worse in all objectives, better in one)."""
    le = F[:, None, 0] <= F[None, :, 0]
    for k in range(1, F.shape[1]):  # per objective: far faster than a reduction over a short last axis
        le &= F[:, None, k] <= F[None, :, k]
    return le & ~le.T  # i <= j everywhere and not j <= i everywhere


def nondominated_rank(F: np.ndarray, n_stop: int | None = None) -> np.ndarray:
    """Fast non-dominated sorting (Deb et al. 2002): front index (0 = Pareto front) of each row of F (n, m).

    With ``n_stop``, sorting stops once at least ``n_stop`` rows are ranked (what survival needs); the rest get
    the rank ``n``.
    """
    n = F.shape[0]
    dom = dominance_matrix(F)
    count = dom.sum(axis=0)  # how many rows dominate each row
    rank = np.full(n, n, dtype=int)
    current = np.flatnonzero(count == 0)
    r, done = 0, 0
    while current.size:
        rank[current] = r
        done += current.size
        if n_stop is not None and done >= n_stop:
            break
        count -= dom[current].sum(axis=0)
        count[current] = -1  # ranked rows leave the count
        current = np.flatnonzero(count == 0)
        r += 1
    return rank


def crowding_distance(F: np.ndarray, rank: np.ndarray) -> np.ndarray:
    """Crowding distance of each row of F (n, m) within its front (inf at a front's extremes).

    Vectorised over rows and objectives: one argsort of ``rank + normalised objective`` orders every column by
    front, then by the objective within the front (so the front boundaries are the same in every column).
    """
    n, m = F.shape
    lo = F.min(axis=0)
    width = F.max(axis=0) - lo
    order = np.argsort(rank[:, None] + (F - lo) / (width * 1.0001 + 1e-300), axis=0, kind="stable")
    cols = np.arange(m)
    fs = F[order, cols]
    rs = np.sort(rank)
    new = np.empty(n, dtype=bool)
    new[0] = True
    np.not_equal(rs[1:], rs[:-1], out=new[1:])
    last = np.empty(n, dtype=bool)
    last[-1] = True
    last[:-1] = new[1:]
    group = np.cumsum(new) - 1
    span = (fs[last] - fs[new])[group]  # (n, m): objective range of each row's front
    gap = np.zeros((n, m))
    gap[1:-1] = fs[2:] - fs[:-2]
    contrib = np.divide(gap, span, out=np.zeros((n, m)), where=span > 0)
    contrib[new | last] = np.inf
    out = np.empty((n, m))
    out[order, cols] = contrib
    return out.sum(axis=1)


def _sbx(p1: np.ndarray, p2: np.ndarray, lo: np.ndarray, hi: np.ndarray, rng: np.random.Generator,
         eta: float, prob: float) -> tuple[np.ndarray, np.ndarray]:
    """Simulated binary crossover with bounds (Deb & Agrawal 1995; the arithmetic of pymoo's SBX).

    A pair is crossed with probability ``prob``, each variable of a crossed pair with probability 0.5; the
    spread factor's distribution is truncated at the bounds so that children stay inside.
    """
    n, d = p1.shape
    r = rng.random((4, n, d))
    do = (r[0][:, :1] < prob) & (r[1] < 0.5) & (np.abs(p1 - p2) > 1e-14)
    y1, y2 = np.minimum(p1, p2), np.maximum(p1, p2)
    dy = np.where(do, y2 - y1, 1.0)
    u, e1 = r[2], 1.0 / (eta + 1.0)

    def betaq(beta: np.ndarray) -> np.ndarray:
        alpha = 2.0 - beta ** -(eta + 1.0)
        ua = u * alpha
        return np.where(ua <= 1.0, np.maximum(ua, 0.0) ** e1, (1.0 / np.maximum(2.0 - ua, 1e-300)) ** e1)

    ch1 = 0.5 * (y1 + y2 - betaq(1.0 + 2.0 * (y1 - lo) / dy) * dy)
    ch2 = 0.5 * (y1 + y2 + betaq(1.0 + 2.0 * (hi - y2) / dy) * dy)
    ch1 = np.minimum(np.maximum(ch1, lo), hi)
    ch2 = np.minimum(np.maximum(ch2, lo), hi)
    swap = r[3] < 0.5
    c1 = np.where(do, np.where(swap, ch2, ch1), p1)
    c2 = np.where(do, np.where(swap, ch1, ch2), p2)
    return c1, c2


def _polynomial_mutation(x: np.ndarray, lo: np.ndarray, hi: np.ndarray, rng: np.random.Generator,
                         eta: float, prob: float) -> np.ndarray:
    """Bounded polynomial mutation (Deb & Goyal 1996; the arithmetic of pymoo's PM), per variable w.p. ``prob``."""
    width = hi - lo
    w = np.where(width > 0, width, 1.0)
    r = rng.random((2,) + x.shape)
    u, mpow = r[0], 1.0 / (eta + 1.0)
    left = u < 0.5
    xy = np.where(left, (hi - x) / w, (x - lo) / w)  # 1 - delta_1 (left) or 1 - delta_2 (right)
    xy_pow = xy ** (eta + 1.0)
    val = np.where(left, 2.0 * u + (1.0 - 2.0 * u) * xy_pow, 2.0 * (1.0 - u) + 2.0 * (u - 0.5) * xy_pow)
    vp = val**mpow
    deltaq = np.where(left, vp - 1.0, 1.0 - vp)
    y = np.minimum(np.maximum(x + deltaq * width, lo), hi)
    return np.where((r[1] < prob) & (width > 0), y, x)


def _tournament(rank: np.ndarray, crowd: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Binary tournament on (rank, crowding distance): ``n`` winners; competitors drawn from random
    permutations, so every individual competes equally often (as pymoo's TournamentSelection)."""
    k = rank.size
    reps = -(-2 * n // k)
    perm = np.concatenate([rng.permutation(k) for _ in range(reps)])[: 2 * n]
    a, b = perm[:n], perm[n:]
    a_wins = (rank[a] < rank[b]) | ((rank[a] == rank[b]) & (crowd[a] >= crowd[b]))
    return np.where(a_wins, a, b)


def _replace_duplicates(Y: np.ndarray, X: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                        rng: np.random.Generator) -> np.ndarray:
    """Offspring equal to a parent or to an earlier offspring are replaced by uniform samples (pymoo
    eliminates duplicates too; copies and clipping at the bounds make exact duplicates common)."""
    n = Y.shape[0]
    same_parent = Y[:, None, 0] == X[None, :, 0]
    same_child = Y[:, None, 0] == Y[None, :, 0]
    for k in range(1, Y.shape[1]):  # per column: far faster than a reduction over a short last axis
        same_parent &= Y[:, None, k] == X[None, :, k]
        same_child &= Y[:, None, k] == Y[None, :, k]
    same_parent = same_parent.any(axis=1)
    same_child &= np.tri(n, n, -1, dtype=bool)
    dup = same_parent | same_child.any(axis=1)
    if dup.any():
        Y = Y.copy()
        Y[dup] = lo + rng.random((int(dup.sum()), Y.shape[1])) * (hi - lo)
    return Y


def nsga2_minimize(
    problem: BoxProblem,
    initial_population: np.ndarray | None,
    *,
    pop_size: int,
    n_gen: int,
    rng: np.random.Generator,
    eta_crossover: float = 15.0,
    prob_crossover: float = 0.9,
    eta_mutation: float = 20.0,
    prob_mutation: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hand-vectorised NSGA-II on ``problem``; returns the final population ``(X, F, rank)``.

    ``initial_population`` (k, 4) is clipped to the bounds and topped up with uniform samples to ``pop_size``.
    Per generation: crowded binary tournament, SBX, polynomial mutation, duplicate replacement, then elitist
    survival of the best ``pop_size`` of parents + offspring by (rank, crowding distance).
    """
    lo, hi = problem.lower_m, problem.upper_m
    d = lo.size
    pm = 1.0 / d if prob_mutation is None else prob_mutation
    X = np.empty((0, d)) if initial_population is None else np.clip(np.asarray(initial_population, float), lo, hi)
    X = X[:pop_size]
    if X.shape[0] < pop_size:
        X = np.concatenate([X, lo + rng.random((pop_size - X.shape[0], d)) * (hi - lo)])
    F = problem.evaluate(X)
    rank = nondominated_rank(F)
    crowd = crowding_distance(F, rank)
    half = (pop_size + 1) // 2
    for _ in range(n_gen):
        parents = _tournament(rank, crowd, 2 * half, rng)
        c1, c2 = _sbx(X[parents[:half]], X[parents[half:]], lo, hi, rng, eta_crossover, prob_crossover)
        Y = _polynomial_mutation(np.concatenate([c1, c2])[:pop_size], lo, hi, rng, eta_mutation, pm)
        Y = _replace_duplicates(Y, X, lo, hi, rng)
        XY = np.concatenate([X, Y])
        FY = np.concatenate([F, problem.evaluate(Y)])
        r = nondominated_rank(FY, n_stop=pop_size)
        cd = crowding_distance(FY, r)
        keep = np.lexsort((-cd, r))[:pop_size]
        # survivors keep the crowding of their full front (as pymoo's RankAndCrowding survival)
        X, F, rank, crowd = XY[keep], FY[keep], r[keep], cd[keep]
    return X, F, rank


def pymoo_minimize(
    problem: BoxProblem,
    initial_population: np.ndarray | None,
    *,
    pop_size: int,
    n_gen: int,
    seed: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The same problem solved by ``pymoo.algorithms.moo.nsga2.NSGA2`` (the oracle); returns ``(X, F, rank)``."""
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.core.problem import Problem
    from pymoo.optimize import minimize
    from pymoo.operators.sampling.rnd import FloatRandomSampling

    lo, hi = problem.lower_m, problem.upper_m
    # pymoo needs xl < xu; a variable pinned at a stroke end gets a sliver of room, clipped back afterwards
    xu = np.where(hi - lo > 1e-12, hi, lo + 1e-12)

    class _Problem(Problem):
        def __init__(self) -> None:
            super().__init__(n_var=lo.size, n_obj=problem.n_obj, xl=lo, xu=xu)

        def _evaluate(self, x, out, *args, **kwargs):  # noqa: ANN001 - pymoo's signature
            out["F"] = problem.evaluate(np.clip(x, lo, hi))

    if initial_population is None:
        sampling = FloatRandomSampling()
    else:
        rng = np.random.default_rng(seed)
        X0 = np.clip(np.asarray(initial_population, float), lo, xu)[:pop_size]
        if X0.shape[0] < pop_size:
            X0 = np.vstack([X0, lo + rng.random((pop_size - X0.shape[0], lo.size)) * (xu - lo)])
        sampling = X0
    algorithm = NSGA2(pop_size=pop_size, sampling=sampling, eliminate_duplicates=True)
    res = minimize(_Problem(), algorithm, ("n_gen", n_gen), seed=seed, verbose=False)
    X = np.clip(res.pop.get("X"), lo, hi)
    F = problem.evaluate(X)
    return X, F, nondominated_rank(F)
