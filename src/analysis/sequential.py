"""Sequential looks: add seeds in batches and decide each verdict once the seeds so far decide it, at a family-wise
error rate ``alpha`` over every verdict and every look (``hydra/sweeper=seeds``, ``seeds=auto``).

A plan looks after every batch of seeds (seeds in order: the first ``batch``, then the next ...) up to a cap of
K = cap / batch looks. Two methods, each valid under optional stopping:

- **AdaStop** (Mathieu et al., "AdaStop: adaptive statistical testing for sound comparisons of deep RL agents";
  ``adastop.MultipleAgentsComparator``): group-sequential permutation tests with a step-down over the
  comparisons and a controlled family-wise error. It compares agents on one score per run, so it decides claim
  2's s_conv comparisons: agents = the minibatch sizes at capacity 500, score = each seed's s_conv (eqs. 4-6),
  comparisons = minibatch 10 against each other one.
- **Group-sequential t-tests** (Lan-DeMets alpha spending over the K planned looks: O'Brien-Fleming type by
  default, Pocock type, or Bonferroni alpha / K per look) for the verdicts that are not a comparison of agents
  on one score per run. Each gets an i.i.d. score per unit, whose mean is tested two-sided (a t-test's p against
  the look's nominal level from the z boundaries): claim 1's eta^2 comparison on s_conv per run, with a seed as
  the unit (eta^2 minibatch - eta^2 capacity over the seed's grid of setups); on s_exp (eqs. 7-9 need two runs),
  with a disjoint pair of seeds as the unit (the pair's eq. 7-9 value per setup); and claim 2's s_exp per
  capacity, per pair of seeds (the mean over capacities of its value at minibatch 10 minus at the other one).

Over the family, Bonferroni: each of the H hypotheses gets alpha / H (AdaStop alpha * c / H for its c
comparisons), so the chance of any wrong decision, at any look, is at most alpha. Without a futility rule a
true null is never decided: it stays open, and at the cap the report says so. The paper's claims are decided
by their parts: supported once every part is decided in its favour, not supported once one is decided against.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from adastop import MultipleAgentsComparator
from scipy import optimize, stats

from src.analysis.panel import Panel, _t_p, eta_squared, moments
from src.analysis.verdicts import BATCH, CAPACITY, CLAIM_1, CLAIM_2

SPENDINGS = ("obrien_fleming", "pocock", "bonferroni")
OPEN = "open"
CLAIM_1_PARTS = {
    "s_conv per run": "claim 1, s_conv per run: minibatch explains more variance than capacity",
    "s_exp per setup": "claim 1, s_exp per setup: minibatch explains more variance than capacity",
}
GRID = 401  # points of the numerical integration of the boundaries (odd: Simpson's rule)


@dataclass(frozen=True)
class Plan:
    """Seeds in batches of ``batch`` up to ``cap``, each verdict decided at family-wise error ``alpha``."""

    batch: int = 10
    cap: int = 100
    alpha: float = 0.05
    spending: str = "obrien_fleming"  # of the group-sequential t-tests: obrien_fleming, pocock or bonferroni
    permutations: int = 10000  # AdaStop's B
    seed: int = 0  # of AdaStop's random permutations

    def __post_init__(self) -> None:
        if self.batch < 2 or self.cap < self.batch or self.cap % self.batch:
            raise ValueError(
                f"seeds: batch must be >= 2 and divide cap, got batch={self.batch}, cap={self.cap} "
                "(AdaStop adds the same number of seeds at every look)"
            )
        if not 0 < self.alpha < 1:
            raise ValueError(f"seeds: alpha must be in (0, 1), got {self.alpha}")
        if self.spending not in SPENDINGS:
            raise ValueError(f"seeds: spending must be one of {SPENDINGS}, got {self.spending!r}")
        if self.permutations < 2:
            raise ValueError(f"seeds: permutations must be >= 2, got {self.permutations}")

    @property
    def looks(self) -> int:
        return self.cap // self.batch

    def seeds_at(self, look: int) -> int:
        """Seeds in hand at look ``look`` (1-based)."""
        return look * self.batch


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


def _exit_gap(z: float, scale: float, x: np.ndarray, f: np.ndarray, sigma: float, target: float) -> float:
    """P(|S_k| >= z scale and no earlier exit) - target, from the density ``f`` (x quadrature weights) of S_{k-1}
    on the grid ``x`` of its continuation region; S_k = S_{k-1} + N(0, sigma^2)."""
    b = z * scale
    return float(f @ (stats.norm.sf((b - x) / sigma) + stats.norm.cdf((-b - x) / sigma))) - target


@functools.lru_cache(maxsize=256)
def boundaries(alpha: float, fractions: tuple[float, ...], spending: str) -> tuple[float, ...]:
    """Two-sided z boundaries c_1..c_K of a group-sequential test at information fractions ``fractions``
    (increasing, the last 1): P(|Z_j| < c_j for j < k, |Z_k| >= c_k) = spent(t_k) - spent(t_{k-1}) under the
    null, where Z_k = S_k / sqrt(t_k) and S is Brownian motion (independent increments: the canonical joint
    distribution). Bonferroni: c_k = z_{alpha / 2K}. Computed by numerical integration over the continuation
    region (Armitage, McPherson and Rowe 1969; Jennison and Turnbull 2000, ch. 19), Simpson's rule."""
    t = np.asarray(fractions, dtype=np.float64)
    if len(t) == 0 or np.any(np.diff(t) <= 0) or t[0] <= 0 or not math.isclose(t[-1], 1.0):
        raise ValueError(f"information fractions must increase to 1, got {fractions}")
    if spending == "bonferroni":
        return (float(stats.norm.isf(alpha / (2 * len(t)))),) * len(t)
    increments = np.diff(spent(alpha, t, spending), prepend=0.0)
    c = [float(stats.norm.isf(increments[0] / 2))]
    x = np.linspace(-c[0] * np.sqrt(t[0]), c[0] * np.sqrt(t[0]), GRID)  # S on the continuation region
    f = stats.norm.pdf(x, scale=np.sqrt(t[0])) * _simpson(GRID) * (x[1] - x[0])  # density x quadrature weight
    for k in range(1, len(t)):
        sigma = np.sqrt(t[k] - t[k - 1])
        z = optimize.brentq(_exit_gap, 1e-6, 40.0, args=(np.sqrt(t[k]), x, f, sigma, increments[k]), xtol=1e-10)
        c.append(float(z))
        y = np.linspace(-z * np.sqrt(t[k]), z * np.sqrt(t[k]), GRID)
        f = (stats.norm.pdf((y[:, None] - x[None, :]) / sigma) / sigma) @ f * _simpson(GRID) * (y[1] - y[0])
        x = y
    return tuple(c)


def nominal_levels(alpha: float, fractions: Sequence[float], spending: str) -> np.ndarray:
    """The two-sided nominal p-value below which look k rejects: 2 (1 - Phi(c_k))."""
    return 2 * stats.norm.sf(np.asarray(boundaries(alpha, tuple(fractions), spending)))


@dataclass(frozen=True)
class Decision:
    """A verdict of the sequential looks: its outcome once decided (else OPEN) and the seeds it took."""

    key: str
    outcome: str
    seeds: int | None  # seeds in hand at the look that decided it; None while open
    estimate: float  # the tested effect at that look (at the last look while open)
    method: str

    @property
    def decided(self) -> bool:
        return self.outcome != OPEN


@dataclass(frozen=True)
class UnitTest:
    """A hypothesis on the mean of i.i.d. unit scores: ``scores[u]`` from seeds u*per_unit .. (u+1)*per_unit-1."""

    key: str
    scores: np.ndarray
    per_unit: int  # seeds per unit: 1 (a seed) or 2 (a disjoint pair of seeds)
    more: str  # the outcome where the mean is decided > 0
    less: str


def unit_test_looks(plan: Plan, per_unit: int) -> tuple[list[int], list[int]]:
    """The plan's looks at which a unit test tests (those with >= 2 units) and its units there."""
    looks = [k for k in range(1, plan.looks + 1) if plan.seeds_at(k) // per_unit >= 2]
    return looks, [plan.seeds_at(k) // per_unit for k in looks]


def sequential_t(scores: np.ndarray, units: Sequence[int], levels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Group-sequential two-sided one-sample t-tests of mean 0 on ``scores`` (..., N), looking at its first
    ``units[j]`` units with nominal level ``levels[j]``: (index of the deciding look or -1, the mean there, or
    at the last look if none decides). NaN scores are left out."""
    scores = np.asarray(scores, dtype=np.float64)
    shape = scores.shape[:-1]
    decided_at = np.full(shape, -1)
    estimate = np.full(shape, np.nan)
    for j, (n, level) in enumerate(zip(units, levels, strict=True)):
        x = scores[..., :n]
        count, mean, var = moments(x, np.ones_like(x))
        with np.errstate(invalid="ignore", divide="ignore"):
            se = np.sqrt(var / count)
            p = np.where(count >= 2, _t_p(mean / se, count - 1, mean, se), np.nan)
        new = (decided_at < 0) & (p < level)
        decided_at = np.where(new, j, decided_at)
        estimate = np.where((decided_at < 0) | new, mean, estimate)
    return decided_at, estimate


def _eta_difference(x: np.ndarray, batch: np.ndarray, capacity: np.ndarray) -> np.ndarray:
    """Per row of x (U, S): eta^2 of minibatch minus eta^2 of capacity over the S setups."""
    w = np.ones_like(x)
    return eta_squared(x, w, batch)[0] - eta_squared(x, w, capacity)[0]


def _pairs(panel: Panel) -> np.ndarray:
    """(S, U) eq. 7-9 value of each setup for the disjoint seed pairs (seeds 2u, 2u + 1)."""
    u = np.arange(panel.n_seeds // 2)
    return panel.pairwise[:, 2 * u, 2 * u + 1]


def unit_tests(panel: Panel) -> list[UnitTest]:
    """The hypotheses the group-sequential t-tests decide (where the panel has the paper's axes)."""
    if not {CAPACITY, BATCH} <= set(panel.setups):
        return []
    batch = panel.setups[BATCH].astype(float).to_numpy()
    capacity = panel.setups[CAPACITY].astype(float).to_numpy()
    tests = []
    if min(len(np.unique(batch)), len(np.unique(capacity))) >= 2:
        pieces = [
            ("s_conv per run", panel.values["convergence_stability"].T, 1),
            ("s_exp per setup", _pairs(panel).T, 2),
        ]
        for part, x, per_unit in pieces:
            tests.append(UnitTest(CLAIM_1_PARTS[part], _eta_difference(x, batch, capacity), per_unit, "yes", "no"))
    if 10 in batch and len(np.unique(capacity)) >= 2:
        pairs = _pairs(panel)
        for b in sorted(set(batch) - {10}):
            caps = sorted(set(capacity[batch == 10]) & set(capacity[batch == b]))
            rows_a = [np.flatnonzero((batch == 10) & (capacity == c))[0] for c in caps]
            rows_b = [np.flatnonzero((batch == b) & (capacity == c))[0] for c in caps]
            with np.errstate(invalid="ignore"):
                d = np.nanmean(pairs[rows_a] - pairs[rows_b], axis=0) if caps else np.full(pairs.shape[1], np.nan)
            key = f"claim 2: s_exp, minibatch 10 vs {int(b)} (per capacity)"
            tests.append(UnitTest(key, d, 2, "10 more stable", "10 less stable"))
    return tests


def adastop_agents(panel: Panel) -> tuple[list[int], np.ndarray] | None:
    """Claim 2's AdaStop agents: the minibatch sizes at capacity 500 (10 first) and their s_conv, (agents, seeds)."""
    if not {CAPACITY, BATCH} <= set(panel.setups):
        return None
    batch = panel.setups[BATCH].astype(float).to_numpy()
    at_500 = panel.setups[CAPACITY].astype(float).to_numpy() == 500
    sizes = sorted(set(batch[at_500]), key=lambda b: (b != 10, b))
    if 10 not in sizes or len(sizes) < 2:
        return None
    rows = [np.flatnonzero(at_500 & (batch == b))[0] for b in sizes]
    return [int(b) for b in sizes], panel.values["convergence_stability"][rows]


@functools.lru_cache(maxsize=64)
def _comparator(plan: Plan, alpha: float, agents: int, data: bytes, looks: int) -> MultipleAgentsComparator:
    """AdaStop's state after ``looks`` looks at ``data`` (agents x seeds, float64 bytes), look by look; cached, so
    that looking again after one more batch costs one look."""
    if looks == 0:
        comparisons = np.array([(0, j) for j in range(1, agents)])
        return MultipleAgentsComparator(
            n=plan.batch, K=plan.looks, B=plan.permutations, comparisons=comparisons, alpha=alpha, seed=plan.seed
        )
    scores = np.frombuffer(data, dtype=np.float64).reshape(agents, -1)
    comparator = copy.deepcopy(
        _comparator(plan, alpha, agents, scores[:, : (looks - 1) * plan.batch].tobytes(), looks - 1)
    )
    if not comparator.is_finished:
        seen = scores[:, : looks * plan.batch]
        comparator.partial_compare({str(a): seen[a] for a in range(agents)}, verbose=False)
    return comparator


def adastop_decisions(plan: Plan, alpha: float, sizes: list[int], scores: np.ndarray, looks: int) -> list[Decision]:
    """Claim 2's s_conv comparisons (minibatch 10 vs each other size at capacity 500) after ``looks`` looks of AdaStop
    at level ``alpha``; a comparison still "equal" at the last look was not rejected: it stays open."""
    if np.isnan(scores[:, : looks * plan.batch]).any():
        raise ValueError("AdaStop needs every seed's s_conv at capacity 500; some run is missing")
    decided_at: dict[int, tuple[str, int]] = {}
    for k in range(1, looks + 1):
        found = _comparator(plan, alpha, len(sizes), scores[:, : k * plan.batch].tobytes(), k).decisions
        for j in range(1, len(sizes)):
            label = found[str(np.array([0, j]))]
            if j not in decided_at and label in ("larger", "smaller"):
                decided_at[j] = ("10 more stable" if label == "larger" else "10 less stable", plan.seeds_at(k))
    method = f"AdaStop (B = {plan.permutations}), family-wise alpha {alpha:.3g}"
    out = []
    for j, b in enumerate(sizes[1:], start=1):
        outcome, seeds = decided_at.get(j, (OPEN, None))
        n = seeds or plan.seeds_at(looks)
        estimate = float(scores[0, :n].mean() - scores[j, :n].mean())
        key = f"claim 2: s_conv, minibatch 10 vs {b} (at capacity 500, per seed)"
        out.append(Decision(key, outcome, seeds, estimate, method))
    return out


def _combined(key: str, parts: list[Decision], more: str, yes: str, no: str, method: str) -> Decision:
    """A claim from its parts: ``yes`` once every part is decided ``more``, ``no`` once any is decided otherwise."""
    against = [d for d in parts if d.decided and d.outcome != more]
    if against:
        first = min(against, key=lambda d: d.seeds or 0)
        return Decision(key, no, first.seeds, first.estimate, method)
    if parts and all(d.decided for d in parts):
        return Decision(key, yes, max(d.seeds or 0 for d in parts), min(d.estimate for d in parts), method)
    return Decision(key, OPEN, None, min((d.estimate for d in parts), default=math.nan), method)


def decide(panel: Panel, plan: Plan) -> list[Decision]:
    """Every sequential verdict after the plan's looks at the panel's seeds (its first ``batch``, ``2 batch`` ...
    seeds in order, up to the cap; an incomplete last batch waits): the claims first, then their parts."""
    looks = min(panel.n_seeds, plan.cap) // plan.batch
    if looks == 0:
        return []
    tests = unit_tests(panel)
    agents = adastop_agents(panel)
    hypotheses = len(tests) + (len(agents[0]) - 1 if agents else 0)
    share = plan.alpha / max(hypotheses, 1)
    found: dict[str, Decision] = {}
    for test in tests:
        planned, units = unit_test_looks(plan, test.per_unit)
        levels = nominal_levels(share, tuple(n / units[-1] for n in units), plan.spending)
        done = [k for k in planned if k <= looks]
        method = f"group-sequential t-test ({plan.spending.replace('_', '-')} spending), alpha {share:.3g}"
        if not done:
            found[test.key] = Decision(test.key, OPEN, None, math.nan, method)
            continue
        j, estimate = sequential_t(test.scores, units[: len(done)], levels[: len(done)])
        outcome = OPEN if j < 0 else (test.more if estimate > 0 else test.less)
        found[test.key] = Decision(
            test.key, outcome, None if j < 0 else plan.seeds_at(done[j]), float(estimate), method
        )
    if agents:
        for d in adastop_decisions(plan, share * (len(agents[0]) - 1), *agents, looks):
            found[d.key] = d
    claims = []
    part_1 = [found[k] for k in CLAIM_1_PARTS.values() if k in found]
    if part_1:
        claims.append(_combined(CLAIM_1, part_1, "yes", "supported", "not supported", "its parts"))
    part_2 = [d for k, d in found.items() if k.startswith("claim 2:")]
    if part_2:
        claims.append(_combined(CLAIM_2, part_2, "10 more stable", "supported", "not supported", "its parts"))
    return [*claims, *found.values()]


def finished(decisions: Sequence[Decision], seeds: int, plan: Plan) -> bool:
    """Whether the sweep stops: every verdict decided, or the cap reached."""
    return seeds >= plan.cap or all(d.decided for d in decisions)


def decide_jobs(jobs: pd.DataFrame, plan: Plan) -> list[Decision]:
    """``decide`` on a sweep's job table (``src.analysis.jobs``), on the panel the
    fixed-sample verdicts use: a diverged run counts at each metric's worst value (``Panel.from_jobs``), so that
    every seed has a score, as AdaStop needs, and a sequential test never drops a run of a look it has made."""
    params = jobs["params"].iloc[0]
    return decide(Panel.from_jobs(jobs, float(params["env.r_min"]), float(params["env.r_max"])), plan)


def plan_of(sweeper: Mapping[str, Any]) -> Plan | None:
    """The plan of a sweeper config with a ``seeds`` node (``hydra/sweeper=seeds``), else None."""
    node = sweeper.get("seeds")
    return Plan(**{k: node[k] for k in node}) if isinstance(node, Mapping) else None


def sequential_columns(table: pd.DataFrame, decisions: Sequence[Decision]) -> pd.DataFrame:
    """verdicts.csv with the sequential decisions beside the verdicts of the same key: ``sequential`` (the outcome,
    or open), ``decided_at_seeds``, ``method``."""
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
    )


def sequential_section(decisions: Sequence[Decision], plan: Plan, seeds: int) -> list[str]:
    """report.md's section on the looks: for each verdict, the seeds at which it was decided, or that it is open."""
    stopped = (
        "every verdict was decided"
        if decisions and all(d.decided for d in decisions)
        else f"the cap of {plan.cap} seeds was reached"
        if seeds >= plan.cap
        else f"it stopped before the cap of {plan.cap} (interrupted, or still running)"
    )
    open_text = f"open at the cap ({plan.cap} seeds)" if seeds >= plan.cap else f"open at {seeds} seeds"
    lines = [
        "## Seeds added until decided (seeds=auto)",
        "",
        f"Seeds in batches of {plan.batch} up to {plan.cap}, every verdict looked at again after each batch, at a "
        f"family-wise error rate of {plan.alpha:g} over every verdict and every look: AdaStop (B = "
        f"{plan.permutations}) for claim 2's s_conv comparisons at capacity 500, group-sequential t-tests with "
        f"{plan.spending.replace('_', '-')} spending for claim 1's η² (per seed; for s_exp per pair of seeds) and "
        "claim 2's s_exp per capacity (per pair of seeds), Bonferroni over the hypotheses (`src.analysis.sequential`). "
        f"{seeds} seeds ran; the sweep stopped because {stopped}. A verdict that is not decided is open: no test "
        "here accepts a null hypothesis.",
        "",
        "| verdict | decided | at seeds | effect at the decision | method |",
        "|---|---|---|---|---|",
    ]
    for d in decisions:
        outcome = d.outcome if d.decided else open_text
        lines.append(f"| {d.key} | {outcome} | {d.seeds or '–'} | {d.estimate:.4f} | {d.method} |")
    return [*lines, ""]
