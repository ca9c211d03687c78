"""A sweep's runs as setups x seeds, and weighted statistics over draws of its seeds.

A seed pairs its runs across setups (the same initial weights, exploration, sampling and start
states: common random numbers), so a draw of seeds is one draw for every setup. A draw is a vector of
counts, how often each original seed is taken; the observed sweep is the draw of all ones. Every
statistic here takes counts of shape (B, m) and returns B values at once, so a verdict is computed for
a thousand resamples in one call.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import stats
from scipy.spatial.distance import squareform

from src.analysis import metrics

PER_RUN = {  # per-run metrics a verdict may test: name -> f(curve, r_min, r_max)
    "convergence_stability": metrics.convergence_stability,
    "stable_gain": metrics.stable_gain,
    "learnings": metrics.learnings,
    "mean_return": lambda c, r_min, r_max: float(np.mean(c)),
    "final_return": lambda c, r_min, r_max: metrics.final_return(c, r_min, r_max, last=max(1, len(c) // 10)),
}


WORST = {  # each per-run metric's worst value: where a diverged run is counted (r_min, r_max) -> value
    "convergence_stability": lambda r_min, r_max: 0.0,
    "stable_gain": lambda r_min, r_max: 0.0,
    "learnings": lambda r_min, r_max: 0.0,
    "mean_return": lambda r_min, r_max: r_min,
    "final_return": lambda r_min, r_max: r_min,
}
DIVERGED = ("worst", "drop")  # how a panel counts diverged runs


@dataclass(frozen=True)
class Panel:
    """setups x seeds: ``values[name]`` is (S, m), NaN where a setup lacks the seed; ``pairwise`` is (S, m, m),
    eqs. 7-9 for each pair of a setup's seeds (NaN on the diagonal and where a run is missing); ``diverged`` (S, m)
    marks the runs that diverged (a non-finite loss or Q-value)."""

    setups: pd.DataFrame  # one row per setup (axis 0 of the arrays): the setup key and its params
    seeds: np.ndarray  # (m,) the original seeds (axis 1)
    values: dict[str, np.ndarray]
    pairwise: np.ndarray
    diverged: np.ndarray | None = None
    _last_pair_sums: tuple | None = field(default=None, init=False, repr=False, compare=False)

    @classmethod
    def from_jobs(cls, jobs: pd.DataFrame, r_min: float, r_max: float, diverged: str = "worst") -> Panel:
        """From a job table (columns setup, seed, params, returns, optionally diverged). A diverged run counts at
        each metric's worst value (``WORST``; 0 for its pairs of eqs. 7-9), so that a setup does not look more
        stable for diverging more often: its flat returns would otherwise score as steady. ``diverged="drop"``
        leaves such runs out instead (the report's sensitivity check)."""
        if diverged not in DIVERGED:
            raise ValueError(f"diverged must be one of {DIVERGED}, got {diverged!r}")
        failed = jobs["diverged"].astype(bool).to_numpy() if "diverged" in jobs else np.zeros(len(jobs), bool)
        if diverged == "drop":
            jobs, failed = jobs[~failed], failed[~failed]
        if jobs.empty:
            raise ValueError("no runs to analyse")
        setups = jobs.drop_duplicates("setup")[["setup", "params"]].reset_index(drop=True)
        params = pd.DataFrame(list(setups["params"]))
        setups = pd.concat([setups[["setup"]], params], axis=1)
        seeds = np.sort(jobs["seed"].astype(int).unique())
        row = {s: i for i, s in enumerate(setups["setup"])}
        column = {s: j for j, s in enumerate(seeds)}
        S, m = len(setups), len(seeds)
        values = {name: np.full((S, m), np.nan) for name in PER_RUN}
        marked = np.zeros((S, m), bool)
        curves: list[list[tuple[int, np.ndarray]]] = [[] for _ in range(S)]
        for setup, seed, returns, failure in zip(jobs["setup"], jobs["seed"], jobs["returns"], failed, strict=True):
            i, j = row[setup], column[int(seed)]
            curve = np.asarray(returns, dtype=np.float64)
            for name, metric in PER_RUN.items():
                values[name][i, j] = WORST[name](r_min, r_max) if failure else metric(curve, r_min, r_max)
            marked[i, j] = failure
            curves[i].append((j, curve))
        pairwise = np.full((S, m, m), np.nan)
        for i, runs in enumerate(curves):
            if len(runs) < 2:
                continue
            index = np.array([j for j, _ in runs])
            square = squareform(metrics.pairwise_experiment_stability(np.stack([c for _, c in runs]), r_min, r_max))
            failure = marked[i, index]
            square[failure, :] = square[:, failure] = 0.0  # a diverged run is as unlike every other run as can be
            np.fill_diagonal(square, np.nan)
            pairwise[i][np.ix_(index, index)] = square
        return cls(setups, seeds, values, pairwise, marked)

    @property
    def n_seeds(self) -> int:
        return len(self.seeds)

    def observed(self) -> np.ndarray:
        """The sweep itself as a draw: counts (1, m) of ones."""
        return np.ones((1, self.n_seeds))

    def pair_sums(self, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, S, m) twice: for each draw, setup and run k, the sum over the other drawn runs l of the pair's
        eqs. 7-9 value weighted c_l, and of c_l alone (the pairs present). One matrix product per setup (BLAS); a
        setup with every run has its weights without one (all but k's). Every s_exp statistic of a draw reads
        these, so the last draw's are kept."""
        if self._last_pair_sums is not None and self._last_pair_sums[0] is counts:
            return self._last_pair_sums[1]
        S, m = self.pairwise.shape[:2]
        total, pairs = np.empty((len(counts), S, m)), np.empty((len(counts), S, m))
        everyone = counts.sum(axis=1, keepdims=True)
        for s, matrix in enumerate(self.pairwise):
            present = ~np.isnan(matrix)
            total[:, s] = counts @ np.where(present, matrix, 0.0)
            full = present.sum() == m * (m - 1) and not present.diagonal().any()
            pairs[:, s] = everyone - counts if full else counts @ present
        object.__setattr__(self, "_last_pair_sums", (counts, (total, pairs)))
        return total, pairs

    def experiment_stability(self, counts: np.ndarray) -> np.ndarray:
        """(B, S): eqs. 7-9 on each draw, the mean over pairs of drawn runs from distinct original seeds.

        A seed drawn twice is never paired with its own copy (that pair, at distance 0, would inflate the
        statistic); with counts c, the pairs of distinct seeds weigh c_k c_l.
        """
        total, pairs = (np.einsum("bsk,bk->bs", sums, counts) for sums in self.pair_sums(counts))
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(pairs > 0, total / pairs, np.nan)

    def experiment_stability_leave_one_out(self, counts: np.ndarray) -> np.ndarray:
        """(B, m, S): eqs. 7-9 on each draw with one copy of seed k left out (NaN where the draw lacks k). With
        c' = c - e_k and a zero diagonal, c'^T M c' = c^T M c - 2 (M c)_k, so every k costs what the draw does."""
        total, pairs = (
            np.einsum("bsk,bk->bs", sums, counts)[:, None, :] - 2 * sums.transpose(0, 2, 1)
            for sums in self.pair_sums(counts)
        )
        with np.errstate(invalid="ignore", divide="ignore"):
            found = np.where(pairs > 0, total / pairs, np.nan)
        return np.where(counts[:, :, None] > 0, found, np.nan)

    def run_experiment_stability(self, counts: np.ndarray) -> np.ndarray:
        """(B, S, m): each run's share of eqs. 7-9 on each draw, its mean with the drawn runs of its setup's other
        seeds (weights c_l). On the observed sweep with every run present, a setup's mean over its runs is its
        experiment stability. The shares of one setup are not independent (each pair counts twice): their mean
        is a U-statistic of degree 2, whose standard error the tests take from ``u_statistic_scale``."""
        total, pairs = self.pair_sums(counts)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(pairs > 0, total / pairs, np.nan)


def u_statistic_scale(n: np.ndarray | float) -> np.ndarray:
    """The delete-one-seed jackknife standard error of the mean of n runs' shares of eqs. 7-9 (a U-statistic of
    degree 2: share_k = R_k / (n - 1), R_k the sum of run k's pairs) over the naive one of n independent values,
    sd / sqrt(n): 2 (n - 1) / (n - 2). The jackknife variance of a U-statistic is consistent (Arvesen 1969) and
    errs high (Efron-Stein); NaN below 3 seeds."""
    n = np.asarray(n, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 2, 2 * (n - 1) / (n - 2), np.nan)


def moments(x: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, mean, variance with ddof 1) along the last axis of ``x`` with weights ``w``; NaNs in x are left out."""
    present = ~np.isnan(x)
    w = np.where(present, w, 0.0)
    x = np.where(present, x, 0.0)
    n = w.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (w * x).sum(-1) / n
        var = (w * (x - mean[..., None]) ** 2).sum(-1) / (n - 1)
    return n, mean, var


def distinct(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The number of distinct units along the last axis: present values of positive weight. A draw that takes one
    seed three times has one unit, not three."""
    return ((w > 0) & ~np.isnan(x)).sum(-1)


def _t_p(t: np.ndarray, df: np.ndarray, difference: np.ndarray, se: np.ndarray) -> np.ndarray:
    """Two-sided p of t; where the standard error is 0: p = 1 for no difference, 0 for a difference."""
    with np.errstate(invalid="ignore"):
        p = 2 * stats.t.sf(np.abs(t), df)
    degenerate = se == 0
    return np.where(degenerate, np.where(difference == 0, 1.0, 0.0), p)


def standard_error_scale(n: np.ndarray, u_statistic: bool) -> np.ndarray | float:
    """``u_statistic_scale(n)`` for seeds' shares of eqs. 7-9, else 1 (independent values)."""
    return u_statistic_scale(n) if u_statistic else 1.0


def paired_t(
    x: np.ndarray, y: np.ndarray, w: np.ndarray, u_statistic: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Paired t-test over the last axis (pairs where both are present), weights w: (mean difference, its
    standard error, two-sided p). NaN where fewer than 2 distinct pairs (a draw of one seed, however often taken,
    decides nothing). With ``u_statistic`` the values are seeds' shares
    of eqs. 7-9 and the standard error is the jackknife's (``u_statistic_scale``)."""
    n, mean, var = moments(x - y, w)
    with np.errstate(invalid="ignore", divide="ignore"):
        se = standard_error_scale(n, u_statistic) * np.sqrt(var / n)
        t = mean / se
    p = _t_p(t, n - 1, mean, se)
    return mean, se, np.where(distinct(x - y, w) >= 2, p, np.nan)


def welch(
    x: np.ndarray, y: np.ndarray, wx: np.ndarray, wy: np.ndarray, u_statistic: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Welch's t-test over the last axis: (difference of means, its standard error, Welch-Satterthwaite degrees
    of freedom, two-sided p). NaN where a side has < 2 distinct units. With ``u_statistic`` each side's variance of its
    mean is the jackknife's (``u_statistic_scale``), as in ``paired_t``."""
    nx, mx, vx = moments(x, wx)
    ny, my, vy = moments(y, wy)
    with np.errstate(invalid="ignore", divide="ignore"):
        ex, ey = (
            standard_error_scale(nx, u_statistic) ** 2 * vx / nx,
            standard_error_scale(ny, u_statistic) ** 2 * vy / ny,
        )
        se2 = ex + ey
        df = se2**2 / (ex**2 / (nx - 1) + ey**2 / (ny - 1))
        se = np.sqrt(se2)
        t = (mx - my) / se
    p = _t_p(t, np.where(se2 > 0, df, 1.0), mx - my, se2)
    return mx - my, se, df, np.where((distinct(x, wx) >= 2) & (distinct(y, wy) >= 2), p, np.nan)


def eta_squared(
    x: np.ndarray, w: np.ndarray, groups: np.ndarray, u_statistic: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """One-way ANOVA of x (..., N) with weights w (..., N) by ``groups`` (N,): (eta squared, p).

    eta^2 = SS_between / SS_total; F = (SS_between / (k - 1)) / (SS_within / (N - k)) (scipy.stats.f). With
    ``u_statistic`` the values are seeds' shares of eqs. 7-9 (one per level and seed) and F is divided by the
    squared jackknife scale of the level with the fewest seeds (``u_statistic_scale``).
    """
    n, mean, _ = moments(x, w)
    present = ~np.isnan(x)
    w = np.where(present, w, 0.0)
    x0 = np.where(present, x, 0.0)
    total = _spread((w * (x0 - mean[..., None]) ** 2).sum(-1), (w * x0**2).sum(-1))
    levels, index = np.unique(groups, return_inverse=True)
    one_hot = np.eye(len(levels))[index]  # (N, k)
    n_g = w @ one_hot  # (..., k)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_g = ((w * x0) @ one_hot) / n_g
    between = np.where((n_g > 0) & (total[..., None] > 0), n_g * (mean_g - mean[..., None]) ** 2, 0.0).sum(-1)
    k = len(levels)
    with np.errstate(invalid="ignore", divide="ignore"):
        eta = np.where(total > 0, between / total, 0.0)
        fewest = np.where(n_g > 0, n_g, np.inf).min(-1)
        f = (between / (k - 1)) / (_within(total, between) / (n - k)) / standard_error_scale(fewest, u_statistic) ** 2
        p = stats.f.sf(f, k - 1, n - k)
    return eta, p


def eta_squared_runs(values: np.ndarray, counts: np.ndarray, groups: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``eta_squared`` of per-run values (S, m) under draws of seeds (B, m), grouped by a factor of the setups
    (S,), from each setup's weighted sums (three matrix products, not B x S x m arrays)."""
    n, k, total, between = _one_way(*run_sums(values, counts), groups)
    with np.errstate(invalid="ignore", divide="ignore"):
        eta = np.where(total > 0, between / total, 0.0)
        f = (between / (k - 1)) / (_within(total, between) / (n - k))
        p = stats.f.sf(f, k - 1, n - k)
    return eta, p


def _one_way(n_s: np.ndarray, s1: np.ndarray, s2: np.ndarray, groups: np.ndarray) -> tuple:
    """A one-way layout's (N, k, SS_total, SS_between) from each setup's weighted count, sum and sum of squares
    (..., S), the setups grouped by ``groups`` (S,)."""
    levels, index = np.unique(groups, return_inverse=True)
    one_hot = np.eye(len(levels))[index]  # (S, k)
    n, total_sum = n_s.sum(-1), s1.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        correction = total_sum**2 / n
        total = _spread(s2.sum(-1) - correction, s2.sum(-1))
        n_g, sum_g = n_s @ one_hot, s1 @ one_hot
        between = np.where(total > 0, np.where(n_g > 0, sum_g**2 / n_g, 0.0).sum(-1) - correction, 0.0)
    return n, len(levels), total, between


def seed_means(values: np.ndarray, rows: Sequence[int]) -> np.ndarray:
    """(B, m): each seed's mean of ``values`` (B, S, m) over the setups ``rows`` (NaN where it has no run there). The
    seed is the unit of every test: a seed's runs share its initial weights, exploration, sampling and start states
    across setups (common random numbers), so they are not independent of each other."""
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a seed with no run at these setups: NaN
        return np.nanmean(values[:, rows], axis=1)


def jackknife_se(leave_one_out: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The delete-one-seed jackknife over a draw of n = sum(counts) seeds: (standard error, distinct seeds).

    ``leave_one_out`` (B, m, ...) is the statistic with one copy of seed k left out; the c_k copies of k all give
    that value, so var = (n - 1) / n * sum_k c_k (theta_k - mean)^2 with mean = sum_k c_k theta_k / n (Efron and
    Stein 1981: it errs high). NaN values (a seed the statistic cannot leave out) are left out."""
    w = np.where(np.isnan(leave_one_out), 0.0, counts.reshape(*counts.shape, *(1,) * (leave_one_out.ndim - 2)))
    theta = np.where(w > 0, leave_one_out, 0.0)
    n = w.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (w * theta).sum(1) / n
        var = (n - 1) / n * (w * (theta - mean[:, None]) ** 2).sum(1)
    return np.sqrt(var), (w > 0).sum(1)


def omega_squared(n_s: np.ndarray, s1: np.ndarray, s2: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """omega^2 of a one-way layout from each setup's weighted count, sum and sum of squares (..., S), the setups
    grouped by ``groups`` (S,): (SS_between - (k - 1) MS_within) / (SS_total + MS_within) (Hays 1963). Unlike
    eta^2 it does not grow with the number of levels k by chance alone, so factors of 19 and of 4 levels compare."""
    n, k, total, between = _one_way(n_s, s1, s2, groups)
    with np.errstate(invalid="ignore", divide="ignore"):
        within = _within(total, between) / (n - k)
        return np.where(total > 0, (between - (k - 1) * within) / (total + within), 0.0)


def run_sums(values: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each setup's weighted count, sum and sum of squares of its per-run values (S, m) on draws (B, m): (B, S)."""
    present = ~np.isnan(values)
    x = np.where(present, values, 0.0)
    return counts @ present.T.astype(np.float64), counts @ x.T, counts @ (x**2).T


def leave_one_out_sums(values: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``run_sums`` with one copy of seed k left out: (B, m, S) each (where the draw lacks k, as if it had it)."""
    present = ~np.isnan(values)
    x = np.where(present, values, 0.0)
    return tuple(
        total[:, None, :] - part.T[None]
        for total, part in zip(run_sums(values, counts), (present.astype(np.float64), x, x**2), strict=True)
    )


def repeated_measures_anova(y: np.ndarray, w: np.ndarray, u_statistic: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Does a factor matter, with the seed as the unit: the one-way repeated-measures ANOVA of y (B, m, k), seed j's
    mean at level l, seeds weighted w (B, m): (F, p). The error term is the seed x level interaction (a split-plot
    design: every seed runs every level), F on (k - 1) eps and (k - 1)(n - 1) eps degrees of freedom with the
    Greenhouse-Geisser eps (1959), which keeps the error rate where the seeds' levels are unequally correlated.
    Seeds missing at a level are left out. With ``u_statistic`` the values are seeds' shares of eqs. 7-9 and F is
    divided by the squared jackknife scale (``u_statistic_scale``)."""
    complete = ~np.isnan(y).any(-1)
    w = np.where(complete, w, 0.0)
    y = np.where(complete[..., None], y, 0.0)
    k = y.shape[-1]
    n = w.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        level = (w[..., None] * y).sum(1) / n[:, None]  # (B, k)
        centred = y - level[:, None, :]
        residual = centred - centred.mean(-1, keepdims=True)  # y_jl - y_j. - y_.l + y_..
        between = n * ((level - level.mean(-1, keepdims=True)) ** 2).sum(-1)
        error = (w[..., None] * residual**2).sum((1, 2))
        covariance = np.einsum("bj,bjk,bjl->bkl", w, residual, residual) / (n - 1)[:, None, None]
        trace = np.trace(covariance, axis1=1, axis2=2)
        eps = np.clip(trace**2 / ((k - 1) * (covariance**2).sum((1, 2))), 1 / (k - 1), 1.0)
        eps = np.where(np.isnan(eps), 1.0, eps)  # no interaction at all: F is 0 / 0 or infinite
        f = (between / (k - 1)) / (_within(between + error, between) / ((k - 1) * (n - 1)))
        f = f / standard_error_scale(n, u_statistic) ** 2
        p = stats.f.sf(f, (k - 1) * eps, (k - 1) * (n - 1) * eps)
    p = np.where(np.isnan(f) & (between == 0), 1.0, p)  # every level the same, on every seed
    return f, np.where((distinct(y[..., 0], w) >= 2) & (k >= 2), p, np.nan)


def _spread(total: np.ndarray, squares: np.ndarray) -> np.ndarray:
    """SS_total, zero where it is only rounding next to the sum of squares (every value the same: nothing to
    explain, eta^2 = 0 and no test)."""
    return np.where(total <= 1e-12 * squares, 0.0, total)


def _within(total: np.ndarray, between: np.ndarray) -> np.ndarray:
    """SS_within = SS_total - SS_between, zero where it is only rounding (every group constant: F is infinite and p
    is 0, as scipy.stats.f_oneway gives, not a sign flipped by rounding)."""
    within = total - between
    return np.where(within <= 1e-12 * np.abs(total), 0.0, within)
