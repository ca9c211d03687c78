"""How likely a verdict is to come out again, and how many seeds it needs.

- **Replication probability**: the predicted probability that an independent sweep of the same size (m new
  seeds) gives the same verdict, drawn in two stages as below at n = m. Resampling the m observed seeds alone
  (the plain bootstrap) would leave out the new sweep's own noise and give about the observed power, a function
  of p alone: at p = 0.005 about 0.80, where a new sweep agrees about 0.73 of the time (Goodman 1992).
- **Predicted replication at n seeds** (the power curve): resampling n out of m seeds alone would treat the
  10 observed seeds as the whole population, so that at n = 100 every verdict looks certain. We draw each
  replicate in two stages instead, a Bayesian bootstrap (Rubin 1981): first a population, weights
  w ~ Dirichlet(1, ..., 1) over the observed seeds (a draw from the posterior of the seeds' distribution),
  then n seeds from it, counts ~ Multinomial(n, w). The first stage carries the uncertainty of the
  estimated effect, so for large n the curve tends to the posterior probability that the effect has the
  observed sign (assurance, O'Hagan et al. 2005), not to 1.
- **Seeds needed** for a target probability: the smallest n on the curve from which on it stays at or above
  the target; None where it does not within the curve.
- **No evidence is not a verdict.** A test that did not reject (``NO_EVIDENCE``) comes out again at few seeds
  whatever the truth, since too few seeds always fail to reject: it gets no replication probability. Its seeds
  needed are those from which its t-test finds a true difference of its metric's margin with probability 0.8 and
  0.95 (``stats.seeds_to_detect``, at the spread of the seeds' differences on the sweep); None where it has no
  margin.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from src.analysis.panel import Panel
from src.analysis.parallel import parallel_map
from src.analysis.stats import seeds_to_detect
from src.analysis.verdicts import NO_EVIDENCE, Verdict, VerdictFunction

SEEDS_GRID = (5, 10, 15, 20, 30, 40, 50, 75, 100, 150, 200)
TARGETS = (0.8, 0.95)
CHUNK = 250  # draws evaluated at once, at most
CHUNK_VALUES = CHUNK * 76 * 100  # draws x setups x seeds of one chunk, at most: the paper's grid at 100 seeds


def predictive_counts(m: int, n: int, resamples: int, rng: np.random.Generator) -> np.ndarray:
    """(resamples, m) counts of n seeds from a Bayesian-bootstrap population: w ~ Dirichlet(1), Multinomial(n, w)."""
    weights = rng.dirichlet(np.ones(m), size=resamples)
    return np.stack([rng.multinomial(n, w) for w in weights]).astype(np.float64)


def outcomes(panel: Panel, verdict: VerdictFunction, draws: Sequence[np.ndarray]) -> list[dict[str, np.ndarray]]:
    """For each array of draws (B_i, m): key -> (B_i,) outcomes of the verdicts, evaluated in chunks of at most CHUNK
    draws and CHUNK_VALUES draws x setups x seeds (the memory of a chunk's arrays: at 1,000 seeds, 25 draws), the
    chunks spread over the CPUs (``parallel_map``). Each draw's outcomes are its own: the chunks do not change them."""
    S, m = panel.pairwise.shape[:2]
    size = min(CHUNK, max(1, CHUNK_VALUES // (S * m)))
    chunks = [
        (i, counts[start : start + size]) for i, counts in enumerate(draws) for start in range(0, len(counts), size)
    ]
    evaluated = parallel_map(functools.partial(_chunk_outcomes, panel, verdict), [c for _, c in chunks], per_worker=1)
    found: list[dict[str, list[np.ndarray]]] = [{} for _ in draws]
    for (i, _), chunk in zip(chunks, evaluated, strict=True):
        for key, outcome in chunk.items():
            found[i].setdefault(key, []).append(outcome)
    return [{key: np.concatenate(parts) for key, parts in by_key.items()} for by_key in found]


def _chunk_outcomes(panel: Panel, verdict: VerdictFunction, counts: np.ndarray) -> dict[str, np.ndarray]:
    return {v.key: v.outcome for v in verdict(panel, counts)}


@dataclass(frozen=True)
class Reliability:
    """A verdict's outcome on the sweep, how often it replicates, and the seeds it needs."""

    verdict: Verdict  # on the sweep itself (B = 1)
    replication: float  # P(same outcome) for an independent sweep of as many seeds (NaN: descriptive, no evidence)
    curve: pd.Series  # predicted P(same outcome) by number of seeds (empty: descriptive, no evidence)
    needed: dict[float, int | None]  # target probability -> seeds (no evidence: to find a difference of the margin)
    seeds: int = 0  # the sweep's seeds

    @property
    def outcome(self) -> str:
        return str(self.verdict.outcome[0])

    @property
    def no_evidence(self) -> bool:
        return self.outcome == NO_EVIDENCE


def seeds_needed(curve: pd.Series, target: float) -> int | None:
    """The smallest n from which on the curve stays >= target; None if it ends below it."""
    below = curve.index[curve.to_numpy() < target]
    if len(below) == 0:
        return int(curve.index[0])
    after = curve.index[curve.index > below.max()]
    return int(after[0]) if len(after) else None


def reliability(
    panel: Panel,
    verdict: VerdictFunction,
    resamples: int = 1000,
    curve_resamples: int = 200,
    seeds_grid: Sequence[int] = SEEDS_GRID,
    seed: int = 0,
) -> list[Reliability]:
    """Every verdict of ``verdict`` on the panel, with its replication probability, its predicted
    replication curve over ``seeds_grid`` and the seeds it needs for each of TARGETS. A descriptive verdict (a
    rank) gets none of them, and a test without evidence (``NO_EVIDENCE``) the seeds to find its margin instead."""
    rng = np.random.default_rng(seed)
    observed = verdict(panel, panel.observed())
    m = panel.n_seeds
    draws = [predictive_counts(m, m, resamples, rng)] if m >= 2 else []
    draws += [predictive_counts(m, n, curve_resamples, rng) for n in seeds_grid]
    evaluated = outcomes(panel, verdict, draws)
    again = evaluated.pop(0) if m >= 2 else {}
    by_n = dict(zip(seeds_grid, evaluated, strict=True))
    found = []
    for v in observed:
        outcome = v.outcome[0]
        if v.descriptive or outcome == NO_EVIDENCE:
            sd = float(v.seed_sd[0]) if v.seed_sd is not None else float("nan")
            needed = {t: None if v.descriptive else seeds_to_detect(sd, v.margin, v.alpha, t) for t in TARGETS}
            found.append(Reliability(v, float("nan"), pd.Series(dtype=float, name=v.key), needed, m))
            continue
        share = float(np.mean(again[v.key] == outcome)) if v.key in again else float("nan")
        curve = pd.Series(
            [float(np.mean(by_n[n][v.key] == outcome)) if v.key in by_n[n] else np.nan for n in seeds_grid],
            index=list(seeds_grid),
            name=v.key,
        ).dropna()
        found.append(Reliability(v, share, curve, {t: seeds_needed(curve, t) for t in TARGETS}, m))
    return found


def table(found: Sequence[Reliability]) -> pd.DataFrame:
    """One row per verdict: outcome, estimate and CI, p, replication probability, seeds needed."""
    rows = []
    for r in found:
        v = r.verdict
        rows.append(
            {
                "verdict": v.key,
                "outcome": r.outcome,
                "estimate": float(v.estimate[0]),
                "ci_low": float(v.low[0]),
                "ci_high": float(v.high[0]),
                "p": float(v.p[0]),
                "margin": v.margin,
                "replication": r.replication,
                **{f"seeds_for_{t:g}": r.needed[t] for t in TARGETS},
                "rule": v.rule,
            }
        )
    frame = pd.DataFrame(rows)
    needed = [f"seeds_for_{t:g}" for t in TARGETS]  # whole seeds, empty where not within the curve
    return frame.astype(dict.fromkeys(needed, "Int64")) if len(frame) else frame
