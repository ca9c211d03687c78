"""Sequential looks: add seeds in batches and decide each of the paper's claims once the seeds so far settle it
(``hydra/sweeper=seeds``, ``seeds=auto``), with every wrong decision's chance bounded over every look.

A plan looks after every batch of seeds (seeds in order: the first ``batch``, then the next ...) up to a cap of
K = cap / batch looks. At each look the report's own verdicts (``src.analysis.verdicts.paper_claims``, the seed
as the unit) are computed on the seeds so far: for each part of a claim its estimate, standard error and degrees
of freedom (claim 1: omega^2 minibatch - omega^2 capacity with the seed jackknife's standard error; claim 2: the
paired t-test over seeds of minibatch 10 against each other size, s_conv and s_exp).

Each part gets **repeated confidence bounds** (Jennison and Turnbull 2000, ch. 9): at look k, estimate -/+
q_k x se, where q_k is the t quantile of the nominal level of a one-sided group-sequential boundary (Lan-DeMets
alpha spending over the K planned looks at information fractions n_k / cap: Pocock type by default, which
spends evenly and so stops early on a clear effect; O'Brien-Fleming type, which keeps nearly the fixed-sample
level at the cap; or Bonferroni alpha / K per look). Over all K looks together, a lower bound lies above the true
effect with chance at most its level. Per claim (each claim gets alpha / 2, as in the fixed report):

- a part is decided **in favour** once its lower bound, at one-sided alpha / 2, is above 0;
- **against** once its upper bound, at one-sided alpha / 2 / H (H parts in the claim, Bonferroni), is below 0;
- **equivalent** once both bounds lie within (-margin, margin), the metric's margin (two one-sided tests);
- the claim is **supported** once every part is in favour (an intersection-union test, Berger 1982), and **not
  supported** once one part is against or equivalent.

A wrong "supported" needs a part with effect <= 0 whose lower bound crossed it: chance <= alpha / 2. A wrong "not
supported" (every effect at least its margin) needs some part's upper bound below its effect: chance <= H x
alpha / 2 / H. So each claim is wrong with chance at most alpha / 2, and the two together at most alpha, however
the looks fall. The sweep stops once both claims are decided, or at the cap; a part the claim no longer needs
stays open. An equivalence is a futility stop: a claim without an effect ends "not supported" instead of running
to the cap.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from scipy import optimize, special, stats

from src.analysis.panel import Panel
from src.analysis.verdicts import CLAIM_1, CLAIM_2, EQUIVALENT, MARGINS, paper_claims

SPENDINGS = ("obrien_fleming", "pocock", "bonferroni")
OPEN = "open"
CLAIMS = {CLAIM_1: ("claim 1,", "yes", "no"), CLAIM_2: ("claim 2:", "10 more stable", "10 less stable")}
GRID = 401  # points of the numerical integration of the boundaries (odd: Simpson's rule)
TAIL = 10.0  # the one-sided boundaries' continuation region starts this many SD below 0 (mass below: < 1e-23)


@dataclass(frozen=True)
class Plan:
    """Seeds in batches of ``batch`` up to ``cap``, the two claims decided at a family-wise error ``alpha``."""

    batch: int = 10
    cap: int = 100
    alpha: float = 0.05
    spending: str = "pocock"  # pocock, obrien_fleming or bonferroni (docs/seeds_auto.md compares them)

    def __post_init__(self) -> None:
        if self.batch < 2 or self.cap < self.batch or self.cap % self.batch:
            raise ValueError(
                f"seeds: batch must be >= 2 and divide cap, got batch={self.batch}, cap={self.cap} "
                "(every look adds the same number of seeds)"
            )
        if not 0 < self.alpha < 1:
            raise ValueError(f"seeds: alpha must be in (0, 1), got {self.alpha}")
        if self.spending not in SPENDINGS:
            raise ValueError(f"seeds: spending must be one of {SPENDINGS}, got {self.spending!r}")

    @property
    def looks(self) -> int:
        return self.cap // self.batch

    def seeds_at(self, look: int) -> int:
        """Seeds in hand at look ``look`` (1-based)."""
        return look * self.batch

    @property
    def fractions(self) -> tuple[float, ...]:
        """Each look's information fraction: its seeds over the cap's."""
        return tuple(self.seeds_at(k) / self.cap for k in range(1, self.looks + 1))


def spent(alpha: float, t: np.ndarray, spending: str) -> np.ndarray:
    """Lan-DeMets spending functions, the two-sided error spent by information fraction t: O'Brien-Fleming
    type 2 - 2 Phi(z_{alpha/2} / sqrt t), Pocock type alpha ln(1 + (e - 1) t)."""
    t = np.asarray(t, dtype=np.float64)
    if spending == "obrien_fleming":
        return 2 * stats.norm.sf(stats.norm.isf(alpha / 2) / np.sqrt(t))
    if spending == "pocock":
        return alpha * np.log1p((math.e - 1) * t)
    raise ValueError(f"no spending function {spending!r}")


def _simpson(n: int) -> np.ndarray:
    w = np.ones(n)
    w[1:-1:2], w[2:-1:2] = 4, 2
    return w / 3


def _exit_gap(z: float, t: float, x: np.ndarray, f: np.ndarray, sigma: float, target: float, sides: int) -> float:
    """P(S_k >= z sqrt(t), or with two sides |S_k| >= it, and no earlier exit) - target, from the density ``f``
    (x quadrature weights) of S_{k-1} on the grid ``x`` of its continuation region; S_k = S_{k-1} + N(0, sigma^2)."""
    b = z * np.sqrt(t)
    below = stats.norm.cdf((-b - x) / sigma) if sides == 2 else 0.0
    return float(f @ (stats.norm.sf((b - x) / sigma) + below)) - target


def _continuation(z: float, t: float, sides: int) -> np.ndarray:
    """The grid of S_k's continuation region: (-b, b) with two sides, else (-TAIL sqrt t, b); b = z sqrt t."""
    return np.linspace(-z * np.sqrt(t) if sides == 2 else -TAIL * np.sqrt(t), z * np.sqrt(t), GRID)


@functools.lru_cache(maxsize=256)
def _design(alpha: float, fractions: tuple[float, ...], spending: str, sides: int) -> tuple[tuple[float, ...], tuple]:
    """A group-sequential test's z boundaries (``boundaries``) and, at each look, the grid x of S_k's continuation
    region with S_k's null density there times the quadrature weights (no exit at any look up to k)."""
    t = np.asarray(fractions, dtype=np.float64)
    if len(t) == 0 or np.any(np.diff(t) <= 0) or t[0] <= 0 or not math.isclose(t[-1], 1.0):
        raise ValueError(f"information fractions must increase to 1, got {fractions}")
    if sides not in (1, 2):
        raise ValueError(f"a boundary has 1 or 2 sides, got {sides}")
    increments = None if spending == "bonferroni" else np.diff(spent(alpha, t, spending), prepend=0.0)
    c: list[float] = []
    paths: list[tuple[np.ndarray, np.ndarray]] = []
    for k in range(len(t)):
        if increments is None:
            z = float(stats.norm.isf(alpha / (sides * len(t))))
        elif k == 0:
            z = float(stats.norm.isf(increments[0] / sides))
        else:
            gap = (t[k], *paths[-1], np.sqrt(t[k] - t[k - 1]), increments[k], sides)
            z = optimize.brentq(_exit_gap, 1e-6, 40.0, args=gap, xtol=1e-10)
        y = _continuation(z, t[k], sides)
        if k == 0:
            f = stats.norm.pdf(y, scale=np.sqrt(t[0]))
        else:
            (x, f), sigma = paths[-1], np.sqrt(t[k] - t[k - 1])
            f = (stats.norm.pdf((y[:, None] - x[None, :]) / sigma) / sigma) @ f
        c.append(float(z))
        paths.append((y, f * _simpson(GRID) * (y[1] - y[0])))
    return tuple(c), tuple(paths)


def boundaries(alpha: float, fractions: tuple[float, ...], spending: str, sides: int = 2) -> tuple[float, ...]:
    """z boundaries c_1..c_K of a group-sequential test at information fractions ``fractions`` (increasing, the
    last 1): P(Z_j < c_j for j < k, Z_k >= c_k) = spent(t_k) - spent(t_{k-1}) under the null (two-sided: |Z_j|),
    where Z_k = S_k / sqrt(t_k) and S is Brownian motion (independent increments: the canonical joint
    distribution). Bonferroni: c_k = z_{alpha / sides K}. Computed by numerical integration over the continuation
    region (Armitage, McPherson and Rowe 1969; Jennison and Turnbull 2000, ch. 19), Simpson's rule."""
    return _design(alpha, tuple(fractions), spending, sides)[0]


def stagewise_tail(alpha: float, fractions: tuple[float, ...], spending: str, look: int, z, drift=0.0):
    """P_drift((K, Z_K) >= (look, z)) in the stage-wise ordering of the one-sided test (``boundaries``, sides=1)
    stopped at ``look`` (0-based) with Z = ``z``: an exit at an earlier look, or no exit before ``look`` and
    Z_look >= z (Jennison and Turnbull 2000, 8.4). S has drift ``drift`` per unit information fraction
    (E Z_k = drift sqrt t_k); the null densities are reweighted by the likelihood ratio exp(drift S - drift^2 t / 2).
    The looks after ``look`` do not enter, and neither does any other stop (non-binding). ``z`` and ``drift``
    broadcast; a float for scalars."""
    c, paths = _design(alpha, tuple(fractions), spending, 1)
    t = fractions
    z, drift = np.asarray(z, dtype=np.float64), np.asarray(drift, dtype=np.float64)

    def beyond(j: int, bound: np.ndarray, d: np.ndarray) -> np.ndarray:
        """P_d(no exit before look j, S_j >= bound)."""
        if j == 0:
            return special.ndtr((d * t[0] - bound) / np.sqrt(t[0]))
        x, f = (a[(slice(None), *([None] * np.ndim(bound * d)))] for a in paths[j - 1])
        step = t[j] - t[j - 1]
        with np.errstate(divide="ignore"):  # in logs: a far drift's factor overflows where the density underflows
            weight = np.exp(np.log(f) + d * x - d**2 * t[j - 1] / 2)
        return np.sum(weight * special.ndtr((x + d * step - bound) / np.sqrt(step)), axis=0)

    exits = sum((beyond(j, np.asarray(c[j] * np.sqrt(t[j])), drift) for j in range(look)), np.zeros(drift.shape))
    total = exits + beyond(look, z * np.sqrt(t[look]), drift)
    return float(total) if total.ndim == 0 else total


def _standardized(estimate, se, df) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Whether each look's statistic has a test (df >= 1, se > 0), its t statistic on the z scale (z = Phi^-1 of
    its t distribution's cdf, as the boundaries' nominal levels take it; in logs, so that a far tail stays finite),
    and the effect per unit of z: estimate / z (se x t / z)."""
    estimate, se, df = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (estimate, se, df)))
    valid = (df >= 1) & (se > 0) & np.isfinite(estimate)
    df, se = np.where(valid, df, 1.0), np.where(valid, se, 1.0)
    estimate = np.where(valid, estimate, 0.0)
    ratio = np.clip(estimate / se, -1e15, 1e15)
    z = np.where(ratio > 0, -special.ndtri_exp(stats.t.logsf(ratio, df)), special.ndtri_exp(stats.t.logcdf(ratio, df)))
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(np.abs(z) > 1e-9, estimate / z, se * stats.norm.pdf(0) / stats.t.pdf(0, df))
    return valid, z, scale


def stagewise_at(effect, estimate, se, df, look: int, plan: Plan, alpha: float) -> np.ndarray:
    """P_effect(an outcome at or beyond the observed one) in the stage-wise ordering (``stagewise_tail``) of an
    effect's one-sided test at ``alpha`` that it is above 0 (``repeated_bounds``' lower bound), the looks stopped at
    ``look`` (0-based) with this estimate, standard error and df (``_standardized``): an effect is a drift of
    effect / (scale sqrt t_look). At effect 0 this is the stage-wise p-value. Arrays broadcast; NaN below 1 df."""
    valid, z, scale = _standardized(estimate, se, df)
    drift = np.asarray(effect) / (scale * np.sqrt(plan.fractions[look]))
    return np.where(valid, stagewise_tail(alpha, plan.fractions, plan.spending, look, z, drift), np.nan)


def after_stopping(estimate: float, se: float, df: float, look: int, plan: Plan, alpha: float) -> tuple[float, float]:
    """Inference on one effect after the looks stopped at ``look`` (0-based), for its one-sided test at ``alpha``
    that it is above 0: the stage-wise ordering p-value, and the median-unbiased estimate, the effect under which
    the observation is the ordering's median (``stagewise_at`` = 0.5; Jennison and Turnbull 2000, 8.4-8.5). At
    the first look they are the fixed-sample one-sided p and the estimate. (NaN, NaN) below 1 df."""
    valid, z, scale = (float(a) for a in _standardized(estimate, se, df))
    if not valid:
        return math.nan, math.nan
    design = (alpha, plan.fractions, plan.spending, look, z)
    t = plan.fractions[look]
    # E Z_look = z at the naive drift. The median lies a few SDs (1 / sqrt t) from it, or, for a statistic that
    # stayed below the earlier boundaries and then jumped, where half the paths would have exited before: between
    # the naive drift and 0, give or take the reach.
    naive, reach = z / np.sqrt(t), 12 / np.sqrt(t)
    low, high = min(naive, 0.0) - reach, max(naive, 0.0) + reach
    drift = optimize.brentq(lambda d: stagewise_tail(*design, d) - 0.5, low, high)
    return stagewise_tail(*design), float(drift * np.sqrt(t) * scale)


def nominal_levels(alpha: float, fractions: Sequence[float], spending: str, sides: int = 2) -> np.ndarray:
    """The nominal p-value (one- or two-sided) below which look k rejects: sides x (1 - Phi(c_k))."""
    return sides * stats.norm.sf(np.asarray(boundaries(alpha, tuple(fractions), spending, sides)))


@dataclass(frozen=True)
class Decision:
    """A verdict of the sequential looks: its outcome once decided (else OPEN), the seeds it took, and its effect
    with the repeated confidence bounds at that look (at the last look while open); after stopping, its stage-wise
    p-value and median-unbiased effect (``after_stopping``; a claim has its parts' largest p and no effect)."""

    key: str
    outcome: str
    seeds: int | None  # seeds in hand at the look that decided it; None while open
    estimate: float
    low: float
    high: float
    method: str
    margin: float = math.nan  # a part's equivalence margin
    p: float = math.nan  # stage-wise one-sided p, in the direction of the outcome (against: below 0; else above)
    median_unbiased: float = math.nan

    @property
    def decided(self) -> bool:
        return self.outcome != OPEN


def look_counts(orders: np.ndarray, plan: Plan, looks: int) -> np.ndarray:
    """(R looks, m) draws: row r looks + k holds the first ``seeds_at(k + 1)`` seeds of order ``orders[r]``."""
    R, m = orders.shape
    counts = np.zeros((R, looks, m))
    for k in range(looks):
        np.put_along_axis(counts[:, k], orders[:, : plan.seeds_at(k + 1)], 1.0, axis=1)
    return counts.reshape(R * looks, m)


def repeated_bounds(
    estimate: np.ndarray, se: np.ndarray, df: np.ndarray, plan: Plan, low_alpha: float, high_alpha: float
) -> tuple[np.ndarray, np.ndarray]:
    """Repeated confidence bounds (R, looks) of an effect from its estimate, standard error and degrees of freedom
    at each look: estimate -/+ the t quantile (its df) of each look's one-sided nominal level (at ``low_alpha``,
    ``high_alpha``) times the standard error; NaN below 1 df."""
    looks = estimate.shape[-1]
    bounds = []
    for alpha, sign in ((low_alpha, -1), (high_alpha, 1)):
        level = nominal_levels(alpha, plan.fractions, plan.spending, sides=1)[:looks]
        with np.errstate(invalid="ignore"):
            q = np.where(df >= 1, stats.t.isf(level, np.maximum(df, 1)), np.nan)
        bounds.append(estimate + sign * q * se)
    return bounds[0], bounds[1]


def _first(decided: np.ndarray) -> np.ndarray:
    """(R,) the first look (index) where ``decided`` (R, looks) holds, or -1."""
    return np.where(decided.any(-1), decided.argmax(-1), -1)


def _at(x: np.ndarray, look: np.ndarray) -> np.ndarray:
    """x (R, looks) at each row's look, the last where it is -1."""
    return x[np.arange(len(x)), np.where(look < 0, x.shape[1] - 1, look)]


PART_CODES = (OPEN, "more", "less", "equivalent")


def claim_looks(
    parts: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray, float]], plan: Plan
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One claim decided from its H parts, each (estimate, se, df, margin) at every look (R, looks): a part's code
    (index into PART_CODES) and first deciding look (-1 while open), (H, R) each, and the claim's code (0 open,
    1 supported, 2 not supported) and deciding look, (R,) each. The lower bounds at one-sided alpha / 2, the upper
    at alpha / 2 / H: see the module's docstring for why each claim is then wrong with chance <= alpha / 2."""
    side = plan.alpha / 2
    codes, firsts = [], []
    for estimate, se, df, margin in parts:
        low, high = repeated_bounds(estimate, se, df, plan, side, side / len(parts))
        with np.errstate(invalid="ignore"):
            code = np.select([low > 0, high < 0, (low > -margin) & (high < margin)], [1, 2, 3], default=0)
        look = _first(code > 0)
        codes.append(np.where(look >= 0, _at(code, look), 0))
        firsts.append(look)
    code, first = np.array(codes), np.array(firsts)
    looks = parts[0][0].shape[-1]
    supported = np.where(code == 1, first, looks).max(0)
    refuted = np.where(code > 1, first, looks).min(0)
    claim = np.select([supported < looks, refuted < looks], [1, 2], default=0)
    return code, first, claim, np.select([claim == 1, claim == 2], [supported, refuted], default=-1)


def sequential_table(
    panel: Panel, plan: Plan, orders: np.ndarray, margins: Mapping[str, float] = MARGINS, after: bool = True
) -> pd.DataFrame:
    """``seeds=auto`` replayed on each order of the panel's seeds (R, m): one row per order and claim or part,
    with its outcome, the seeds at its decision (0 while open), a part's estimate and repeated bounds there (at the
    look where the sweep stopped while open), its margin, and the seeds at which the sweep stops (both claims
    decided, or every look made). A part decided after the sweep stopped stays open: its claim no longer needed
    it. With ``after``, each part's inference after stopping (``after_stopping``) at that look: ``p_stagewise``
    and ``median_unbiased``, of its test against 0 in the direction of its outcome (against: below 0; else above
    0); a claim's p is its parts' largest (the intersection-union test's)."""
    looks = min(orders.shape[1], plan.cap) // plan.batch
    columns = ["order", "key", "outcome", "seeds", "estimate", "low", "high", "margin", "stopped"]
    columns += ["p_stagewise", "median_unbiased"] if after else []
    if looks == 0:
        return pd.DataFrame(columns=columns)
    found = paper_claims(panel, look_counts(orders, plan, looks), dict(margins))
    claims = []
    for claim, (prefix, more, less) in CLAIMS.items():
        parts = [v for v in found if v.key.startswith(prefix) and v.se is not None]
        if parts:
            arrays = [(v.estimate.reshape(-1, looks), v.se.reshape(-1, looks), v.df.reshape(-1, looks)) for v in parts]
            decided = claim_looks([(*a, v.margin) for a, v in zip(arrays, parts, strict=True)], plan)
            claims.append((claim, (more, less), parts, arrays, decided))
    at = [decided[3] for *_, decided in claims]
    stop = np.where(np.min(at, axis=0) >= 0, np.max(at, axis=0), looks - 1)
    rows: list[pd.DataFrame] = []
    for claim, (more, less), parts, arrays, (code, first, outcome, claim_at) in claims:
        code = np.where((first >= 0) & (first <= stop), code, 0)  # decided after the stop: never seen
        look = np.where(code > 0, first, stop)
        labels = np.array([OPEN, more, less, EQUIVALENT])
        part_rows = []
        for v, c, k, (estimate, se, df) in zip(parts, code, look, arrays, strict=True):
            low, high = repeated_bounds(estimate, se, df, plan, plan.alpha / 2, plan.alpha / 2 / len(parts))
            part = _rows(v.key, labels[c], np.where(c > 0, k, -1), plan.batch, _at(estimate, k), _at(low, k),
                         _at(high, k)).assign(margin=v.margin)  # fmt: skip
            if after:
                inferred = [
                    _after(e, s, d, j, plan, len(parts), against=o == 2)
                    for e, s, d, j, o in zip(_at(estimate, k), _at(se, k), _at(df, k), k, c, strict=True)
                ]
                part[["p_stagewise", "median_unbiased"]] = np.array(inferred, dtype=np.float64).reshape(-1, 2)
            part_rows.append(part)
        claim_outcome = np.array([OPEN, "supported", "not supported"])[outcome]
        head = _rows(claim, claim_outcome, claim_at, plan.batch, np.min([r["estimate"] for r in part_rows], 0))
        if after:
            head = head.assign(p_stagewise=np.max([r["p_stagewise"] for r in part_rows], 0), median_unbiased=np.nan)
        rows += [head, *part_rows]
    table = pd.concat(rows, ignore_index=True)
    table["stopped"] = np.tile((stop + 1) * plan.batch, len(rows))
    return table.reindex(columns=columns)


def outcome_test(plan: Plan, parts: int, against: bool) -> tuple[int, float]:
    """The one-sided test a part's inference after stopping takes, in the direction of its outcome, as (sign, alpha):
    a part decided against is the test of its effect below 0 at the upper bounds' level (alpha / 2 / parts), that
    is of the mirrored effect above 0; any other is the test above 0 at the lower bound's (alpha / 2)."""
    return (-1, plan.alpha / 2 / parts) if against else (1, plan.alpha / 2)


def _after(estimate: float, se: float, df: float, look: int, plan: Plan, parts: int, against: bool):
    """``after_stopping`` of a part, in the direction of its outcome (``outcome_test``)."""
    sign, alpha = outcome_test(plan, parts, against)
    p, median = after_stopping(sign * estimate, se, df, look, plan, alpha)
    return p, sign * median


def _rows(key: str, outcome: np.ndarray, look: np.ndarray, batch: int, estimate, low=np.nan, high=np.nan):
    """A claim's or part's rows of ``sequential_table``, one per order; seeds 0 while open."""
    seeds = np.where(look >= 0, (look + 1) * batch, 0)
    return pd.DataFrame({"order": np.arange(len(outcome)), "key": key, "outcome": outcome, "seeds": seeds,
                         "estimate": estimate, "low": low, "high": high})  # fmt: skip


def method(plan: Plan, what: str = "the claims") -> str:
    return f"repeated confidence bounds ({plan.spending.replace('_', '-')} spending), {what} at alpha {plan.alpha:g}"


def paired_decision(key: str, differences: Sequence[float], plan: Plan, margin: float) -> Decision:
    """One paired comparison decided by the plan's looks at its seeds in order (``differences``: each seed's
    difference; look k has the first ``seeds_at(k)``; an incomplete last batch waits): the mean difference over
    the seeds so far with the paired t-test's standard error (the seed as the unit), decided as a claim of one part
    (``claim_looks``): "more" once its lower bound at one-sided alpha / 2 is above 0, "less" once its upper bound
    at alpha / 2 is below 0, "equivalent" once both lie within (-margin, margin); else open. Its estimate and
    repeated bounds, stage-wise p and median-unbiased estimate are those of the look that decided it (the last
    while open)."""
    d = np.asarray(differences, dtype=np.float64)
    looks = min(len(d), plan.cap) // plan.batch
    if looks == 0:
        raise ValueError(f"a paired decision needs a first batch of {plan.batch} seeds, got {len(d)}")
    n = np.array([plan.seeds_at(k) for k in range(1, looks + 1)])
    estimate = np.array([d[:k].mean() for k in n])[None, :]
    se = np.array([d[:k].std(ddof=1) / math.sqrt(k) for k in n])[None, :]
    df = (n - 1.0)[None, :]
    code, first, _, _ = claim_looks([(estimate, se, df, margin)], plan)
    c = int(code[0, 0])
    look = int(first[0, 0]) if c > 0 else looks - 1
    low, high = repeated_bounds(estimate, se, df, plan, plan.alpha / 2, plan.alpha / 2)
    p, median = _after(estimate[0, look], se[0, look], df[0, look], look, plan, 1, against=c == 2)
    seeds = plan.seeds_at(look + 1) if c > 0 else None
    what = "the comparison"
    return Decision(key, PART_CODES[c], seeds, float(estimate[0, look]), float(low[0, look]), float(high[0, look]),
                    method(plan, what), margin, p, median)  # fmt: skip


def decide(panel: Panel, plan: Plan, margins: Mapping[str, float] = MARGINS) -> list[Decision]:
    """The sequential verdicts after the plan's looks at the panel's seeds in order (its first ``batch``,
    ``2 batch`` ... seeds, up to the cap; an incomplete last batch waits): each claim, then its parts."""
    table = sequential_table(panel, plan, np.arange(panel.n_seeds)[None, :], margins)
    return [
        Decision(
            r.key,
            r.outcome,
            int(r.seeds) or None,
            r.estimate,
            r.low,
            r.high,
            method(plan),
            r.margin,
            r.p_stagewise,
            r.median_unbiased,
        )  # fmt: skip
        for r in table.itertuples()
    ]


def finished(decisions: Sequence[Decision], seeds: int, plan: Plan) -> bool:
    """Whether the sweep stops: every claim decided (none, on a grid without the paper's axes: nothing to wait
    for), or the cap reached."""
    return seeds >= plan.cap or all(d.decided for d in decisions if d.key in CLAIMS)


def decide_jobs(jobs: pd.DataFrame, plan: Plan, margins: Mapping[str, float] = MARGINS) -> list[Decision]:
    """``decide`` on a sweep's job table (``src.analysis.jobs``), on the panel the fixed-sample verdicts use: a
    diverged run counts at each metric's worst value (``Panel.from_jobs``), so that a sequential look never drops
    a run it has seen."""
    params = jobs["params"].iloc[0]
    return decide(Panel.from_jobs(jobs, float(params["env.r_min"]), float(params["env.r_max"])), plan, margins)


def plan_of(sweeper: Mapping[str, Any]) -> Plan | None:
    """The plan of a sweeper config with a ``seeds`` node (``hydra/sweeper=seeds``), else None."""
    node = sweeper.get("seeds")
    return Plan(**{k: node[k] for k in node}) if isinstance(node, Mapping) else None


def sequential_columns(table: pd.DataFrame, decisions: Sequence[Decision]) -> pd.DataFrame:
    """verdicts.csv with the sequential decisions beside the verdicts of the same key: ``sequential`` (the outcome,
    or open), ``decided_at_seeds``, ``sequential_method``, and the inference after stopping: ``stagewise_p``,
    ``median_unbiased``."""
    if not decisions:
        return table
    by_key = {d.key: d for d in decisions}
    rows = set(table["verdict"]) if "verdict" in table else set()
    extra = pd.DataFrame({"verdict": [d.key for d in decisions if d.key not in rows]})
    table = pd.concat([table, extra], ignore_index=True)
    found = [by_key.get(key) for key in table["verdict"]]
    return table.assign(
        sequential=[d.outcome if d else None for d in found],
        decided_at_seeds=pd.array([d.seeds if d else None for d in found], dtype="Int64"),
        sequential_method=[d.method if d else None for d in found],
        stagewise_p=[d.p if d else None for d in found],
        median_unbiased=[d.median_unbiased if d else None for d in found],
    )


def sequential_section(decisions: Sequence[Decision], plan: Plan, seeds: int) -> list[str]:
    """report.md's section on the looks: for each claim and part, the seeds at which it was decided, or that it is
    open, with its effect and repeated confidence bounds there."""
    claims = [d for d in decisions if d.key in CLAIMS]
    stopped = (
        "both claims were decided"
        if claims and all(d.decided for d in claims)
        else f"the cap of {plan.cap} seeds was reached"
        if seeds >= plan.cap
        else f"it stopped before the cap of {plan.cap} (interrupted, or still running)"
    )
    open_text = f"open at the cap ({plan.cap} seeds)" if seeds >= plan.cap else f"open at {seeds} seeds"
    lines = [
        "## Seeds added until decided (seeds=auto)",
        "",
        f"Seeds in batches of {plan.batch} up to {plan.cap}. After each batch the report's own statistics (the seed "
        "as the unit) are computed on the seeds so far, and each part of a claim gets repeated confidence bounds "
        f"({plan.spending.replace('_', '-')} alpha spending over the looks): in favour once its lower bound is "
        "above 0, against once its upper bound is below 0, equivalent once both lie within its margin. A claim is "
        "supported once every part is in favour, not supported once one is against or equivalent; each claim is "
        f"wrong with chance at most {plan.alpha / 2:g} over every look (`src.analysis.sequential`, "
        f"docs/seeds_auto.md). {seeds} seeds ran; the sweep stopped because {stopped}. A part that its claim no "
        "longer needed stays open.",
        "",
        "After stopping, each part's effect at its decision (at the stop while open) is biased away from 0, since "
        "a look stops where an estimate happens to be large. The *median-unbiased* effect corrects it, and the "
        "*stage-wise p* is the one-sided p-value of the part's test in the direction of its outcome (against: "
        "below 0; else above 0), a claim's being its parts' largest. Both order the outcomes by the look that "
        "stopped, then by the statistic (Jennison and Turnbull 2000, 8.4-8.5), and equal the fixed-sample ones "
        "at the first look. The verdicts above treat the seeds that ran as if their number had been fixed in "
        "advance: they corroborate these and do not replace them.",
        "",
        "| verdict | decided | at seeds | effect at the decision | repeated bounds | median-unbiased effect | "
        "stage-wise p |",
        "|---|---|---|---|---|---|---|",
    ]
    for d in decisions:
        outcome = d.outcome if d.decided else open_text + _open_reason(d, decisions)
        bounds = f"[{d.low:.4f}, {d.high:.4f}]" if np.isfinite([d.low, d.high]).all() else "–"
        median = f"{d.median_unbiased:.4f}" if np.isfinite(d.median_unbiased) else "–"
        p = f"{d.p:.2g}" if np.isfinite(d.p) else "–"
        lines.append(f"| {d.key} | {outcome} | {d.seeds or '–'} | {d.estimate:.4f} | {bounds} | {median} | {p} |")
    return [*lines, ""]


def _open_reason(d: Decision, decisions: Sequence[Decision]) -> str:
    """Why an open verdict is open: a claim, which parts it waits for; a part, what its bounds still allow."""
    if d.key in CLAIMS:
        waiting = [p for p in decisions if p.key.startswith(CLAIMS[d.key][0]) and p.key not in CLAIMS and not p.decided]
        return f": {len(waiting)} part{'s' * (len(waiting) != 1)} open, none against"
    if not np.isfinite([d.low, d.high]).all():
        return ": too few seeds for bounds"
    beyond = f" and reach beyond ±{d.margin:g} (no equivalence)" if np.isfinite(d.margin) else ""
    return f": its bounds contain 0 (no effect shown){beyond}"
