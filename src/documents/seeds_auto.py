"""Regenerate docs/seeds_auto.md: how ``seeds=auto`` decides, its error rates by simulation, and the seeds it
uses, replayed on random orders of the 100-seed grids' seeds.

    python -m src.seeds_auto [orders=200] [seed=0] [out=DIR] [mlflow.tracking_uri=URI]

Reads the paper's grid with 100 seeds at 50 and 300 episodes from the store (``python -m src.seeds`` trains
them; a grid missing from the store is trained here, as there), then replays ``seeds=auto`` on ``orders``
random orders of their seeds, from the stored runs with no training, under each spending function.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from src.analysis.panel import Panel
from src.analysis.sequential import (
    CLAIMS,
    OPEN,
    SPENDINGS,
    Plan,
    claim_looks,
    outcome_test,
    sequential_table,
    stagewise_at,
)
from src.analysis.verdicts import MARGINS, NO_EVIDENCE, paper_claims
from src.documents.common import SWEEPS, command_line, provenance, run_train, sweep_tables, write_document
from src.tracking.connection import open_experiment

GRIDS = ("DDQN 50", "DDQN 300")  # of SWEEPS: the grids replayed
SET_SIZES = (5, 10, 20, 25, 50)  # disjoint sets of the 100 seeds, for the smallest n that settles a verdict
AGREE = 0.8  # the share of disjoint sets that must agree with the 100-seed verdict
SIMULATED = 20000  # replicates of each simulated world


def agreement(panel: Panel, size: int) -> dict[str, float]:
    """Each paper verdict: the share of the disjoint sets of ``size`` seeds whose fixed-sample outcome is the one on
    all the panel's seeds."""
    sets = panel.n_seeds // size
    counts = np.zeros((sets + 1, panel.n_seeds))
    counts[0] = 1.0
    for k in range(sets):
        counts[k + 1, k * size : (k + 1) * size] = 1.0
    return {v.key: float(np.mean(v.outcome[1:] == v.outcome[0])) for v in paper_claims(panel, counts)}


def settled_at(panel: Panel) -> dict[str, int | None]:
    """Each verdict: the smallest n of SET_SIZES at which at least AGREE of the disjoint n-seed sets agree with the
    verdict on all the seeds (None: no such n); an n with fewer than two disjoint sets is not tried."""
    found: dict[str, int | None] = {}
    for n in [n for n in SET_SIZES if panel.n_seeds // n >= 2]:
        for key, share in agreement(panel, n).items():
            found.setdefault(key, None)
            if found[key] is None and share >= AGREE:
                found[key] = n
    return found


def same(sequential: pd.Series, fixed: str) -> pd.Series:
    """Whether a replayed outcome is the fixed-sample one on all seeds: an open verdict matches "no evidence"."""
    return sequential.replace(OPEN, NO_EVIDENCE) == fixed


def replay_section(name: str, panel: Panel, orders: np.ndarray) -> list[str]:
    """One grid: each claim and part under each spending, replayed on the orders, against the 100-seed verdicts."""
    full = {v.key: str(v.outcome[0]) for v in paper_claims(panel, panel.observed())}
    settled = settled_at(panel)
    lines = [
        f"### {name} episodes",
        "",
        f"*Settled at n*: the smallest n of {', '.join(map(str, SET_SIZES))} at which at least {AGREE:.0%} of the "
        f"disjoint n-seed sets give the {panel.n_seeds}-seed verdict (fixed sample; none for a verdict that is no "
        "evidence, since too few seeds always fail to reject). *Seeds*: where decided, the "
        "seeds at the decision, mean and 90th percentile over the orders. *Same*: the share of orders whose "
        f'outcome is the {panel.n_seeds}-seed verdict (open counts as "no evidence").',
        "",
        f"| verdict | on {panel.n_seeds} seeds | settled at n | spending | decided | seeds: mean, p90 | same | "
        "sweep stops at: mean, p90 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for spending in SPENDINGS:
        table = sequential_table(panel, Plan(spending=spending), orders, after=False)
        stops = table.groupby("order")["stopped"].first()
        stop = f"{stops.mean():.1f}, {stops.quantile(0.9):.0f}"
        for key, rows in table.groupby("key", sort=False):
            decided = rows[rows["outcome"] != OPEN]
            seeds = f"{decided['seeds'].mean():.1f}, {decided['seeds'].quantile(0.9):.0f}" if len(decided) else "–"
            at = "–" if full[key] == NO_EVIDENCE else settled.get(key) or f"> {SET_SIZES[-1]}"
            lines.append(
                f"| {key} | {full[key]} | {at} | {spending.replace('_', '-')} | "
                f"{len(decided) / len(rows):.1%} | {seeds} | {same(rows['outcome'], full[key]).mean():.1%} | "
                f"{stop if key in CLAIMS else ''} |"
            )
    return [*lines, ""]


def _world(effects: list[float], plan: Plan, margin: float, rng: np.random.Generator, replicates: int) -> tuple:
    """A claim of len(effects) parts, each the mean of per-seed N(effect, 1) scores, looked at the plan's looks:
    each part's (estimate, se, df, margin) at every look, and ``claim_looks`` on them."""
    looks = np.arange(1, plan.looks + 1) * plan.batch
    parts = []
    for effect in effects:
        x = rng.standard_normal((replicates, plan.cap)) + effect
        total, squares = np.cumsum(x, axis=1)[:, looks - 1], np.cumsum(x**2, axis=1)[:, looks - 1]
        mean = total / looks
        se = np.sqrt((squares - looks * mean**2) / (looks - 1) / looks)
        parts.append((mean, se, np.broadcast_to(looks - 1.0, mean.shape), margin))
    return parts, claim_looks(parts, plan)


WORLDS = {  # name -> (the parts' effects in units of a seed's SD, the outcome that is wrong there)
    "false claim, least favourable: one part 0, two certain": ([0.0, 5.0, 5.0], 1),
    "true claim, least favourable: every part at its margin": ([0.5, 0.5, 0.5], 2),
    "no effect anywhere (the nulls)": ([0.0, 0.0, 0.0], 1),
    "mixed: one part 0, one small (0.3), one clear (1.0)": ([0.0, 0.3, 1.0], 1),
}


def simulation_section(rng: np.random.Generator, replicates: int = SIMULATED) -> list[str]:
    """Each design's error rate and seeds in simulated worlds of one claim with three parts, margin 0.5 SD."""
    lines = [
        "## Its error rates, by simulation",
        "",
        f"One claim of three parts, each part the mean of per-seed scores N(effect, 1), margin 0.5, the default plan "
        f"(batches of 10 up to 100, the claim at one-sided α / 2 = 0.025); {replicates:,} seeded replicates per world "
        f"(Monte-Carlo SE of a rate near 0.025: {np.sqrt(0.025 * 0.975 / replicates):.4f}). *Wrong*: the rate of "
        "the outcome that is wrong in that world "
        "(supported for a false claim, not supported for a true one). `tests/test_sequential.py` checks the two "
        "least favourable worlds against 0.025 for every spending.",
        "",
        "| world | spending | wrong | supported | not supported | open at the cap | seeds: mean |",
        "|---|---|---|---|---|---|---|",
    ]
    for world, (effects, wrong) in WORLDS.items():
        for spending in SPENDINGS:
            plan = Plan(spending=spending)
            _, (_, _, claim, at) = _world(effects, plan, 0.5, rng, replicates)
            seeds = np.where(at >= 0, (at + 1) * plan.batch, plan.cap)
            lines.append(
                f"| {world} | {spending.replace('_', '-')} | {np.mean(claim == wrong):.4f} | "
                f"{np.mean(claim == 1):.3f} | {np.mean(claim == 2):.3f} | {np.mean(claim == 0):.3f} | "
                f"{seeds.mean():.1f} |"
            )
    return [*lines, ""]


def _above(effect: float, part: tuple, code: np.ndarray, look: np.ndarray, plan: Plan, parts: int):
    """Whether each replicate's median-unbiased estimate of a simulated part lies above its true ``effect``, and its
    stage-wise p, in the direction of its outcome (``outcome_test``): the median-unbiased estimate is above the
    effect where the stage-wise tail at the effect is below 1/2 (above 1/2 for a mirrored effect)."""
    rows = np.arange(len(look))
    estimate, se, df = (a[rows, look] for a in part[:3])
    above, p = np.zeros(len(look), dtype=bool), np.zeros(len(look))
    for k in np.unique(look):
        for against in (False, True):
            m = (look == k) & ((code == 2) == against)
            sign, alpha = outcome_test(plan, parts, against)
            tail = stagewise_at(sign * effect, sign * estimate[m], se[m], df[m], k, plan, alpha)
            above[m] = tail > 0.5 if against else tail < 0.5
            p[m] = stagewise_at(0.0, sign * estimate[m], se[m], df[m], k, plan, alpha)
    return above, p


def after_simulation_section(rng: np.random.Generator, replicates: int = SIMULATED) -> list[str]:
    """The estimates after stopping in the simulated worlds (default plan): how often the naive and the
    median-unbiased estimates lie above the true effect, and the stage-wise p of a part without effect."""
    plan = Plan()
    lines = [
        "In the simulated worlds above (Pocock, the default), each part's estimate where its claim stopped (at its "
        "own decision if earlier). *Above*: the share of replicates whose estimate is above the true effect; a "
        "median-unbiased estimate has 50 %. *p ≤ 0.025*: the share of replicates whose stage-wise p (in favour) is "
        "at most 0.025, which for a part without effect is its error rate.",
        "",
        "| world | part's effect | naive estimate: above | median-unbiased: above | stage-wise p ≤ 0.025 | "
        "seeds: mean |",
        "|---|---|---|---|---|---|",
    ]
    for world, (effects, _) in WORLDS.items():
        parts, (code, first, _, at) = _world(effects, plan, 0.5, rng, replicates)
        stop = np.where(at >= 0, at, plan.looks - 1)
        for h, effect in enumerate(effects):
            seen = np.where((first[h] >= 0) & (first[h] <= stop), code[h], 0)
            look = np.where(seen > 0, first[h], stop)
            naive = parts[h][0][np.arange(replicates), look]
            above, p = _above(effect, parts[h], seen, look, plan, len(effects))
            lines.append(
                f"| {world} | {effect:g} | {np.mean(naive > effect):.1%} | {np.mean(above):.1%} | "
                f"{np.mean((p <= 0.025) & (seen != 2)):.4f} | {np.mean((look + 1) * plan.batch):.1f} |"
            )
    return [*lines, ""]


def after_replay_section(name: str, panel: Panel, orders: np.ndarray) -> list[str]:
    """One grid, the default plan replayed on the orders: each part's naive and median-unbiased estimates where the
    replay stopped, against its estimate on all the panel's seeds."""
    full = {v.key: float(v.estimate[0]) for v in paper_claims(panel, panel.observed())}
    table = sequential_table(panel, Plan(), orders)
    lines = [
        f"**{name} episodes.** Each part's estimate where the replay of `seeds=auto` (Pocock) stopped, beside its "
        f"estimate on all {panel.n_seeds} seeds: the median over the {len(orders)} orders of the difference, and "
        f"the share of orders above the {panel.n_seeds}-seed estimate. A part decided at the first look has the "
        "two estimates equal (that look is a fixed-sample test): a difference from the "
        f"{panel.n_seeds}-seed estimate there is the statistic's own bias at few seeds, which no stopping rule "
        "corrects.",
        "",
        f"| part | on {panel.n_seeds} seeds | naive: median difference, above | median-unbiased: median difference, "
        "above | stage-wise p: median |",
        "|---|---|---|---|---|",
    ]
    for key, rows in table[~table["key"].isin(CLAIMS)].groupby("key", sort=False):
        naive, median = rows["estimate"] - full[key], rows["median_unbiased"] - full[key]
        lines.append(
            f"| {key} | {full[key]:.4f} | {naive.median():+.4f}, {np.mean(naive > 0):.0%} | "
            f"{median.median():+.4f}, {np.mean(median > 0):.0%} | {rows['p_stagewise'].median():.2g} |"
        )
    return [*lines, ""]


def generate(uri: str, experiment: str, out: Path, extra: list[str], orders: int, seed: int) -> Path:
    """Read (or train) the grids into ``experiment`` of the store ``uri``, replay them on ``orders`` orders of their
    seeds (drawn from ``seed``), and write ``out/seeds_auto.md``; the document's path."""
    start = time.perf_counter()
    base = ["experiment=paper_grid", f"mlflow.experiment={experiment}"]
    tasks = {name: ["seed=range(100)", *SWEEPS[name], *extra] for name in GRIDS}
    for task in tasks.values():
        run_train(uri, [*base, *task])
    client, experiment_id = open_experiment(uri, experiment)
    rng = np.random.default_rng(seed)
    sections, after = [], []
    for name, task in tasks.items():
        _, jobs, _ = sweep_tables(client, experiment_id, task, experiment)
        panel = Panel.from_jobs(jobs, 0.0, 200.0)
        permutations = np.stack([rng.permutation(panel.n_seeds) for _ in range(orders)])
        sections += replay_section(name.split()[1], panel, permutations)
        after += after_replay_section(name.split()[1], panel, permutations)
    simulated = simulation_section(rng)
    after_simulated = after_simulation_section(rng)
    margins = ", ".join(f"{k} {v:g}" for k, v in MARGINS.items())
    doc = [
        "# `seeds=auto`: add seeds until the paper's claims are decided",
        "",
        f"Generated by `{command_line('src.seeds_auto', extra=extra)}"
        + (f" orders={orders}" if orders != 200 else "")
        + (f" seed={seed}" if seed else "")
        + "`; do not edit by hand.",
        "",
        *provenance(),
        f"- Generating this document took {time.perf_counter() - start:.0f} s (the grids read back from MLflow "
        f"experiment `{experiment}`; `python -m src.seeds` trains them).",
        "",
        "```bash",
        "python -m src.train experiment=paper_grid seeds=auto                  # batches of 10 seeds, up to 100",
        "python -m src.train experiment=paper_grid seeds=auto hydra.sweeper.seeds.spending=obrien_fleming",
        "```",
        "",
        "`seeds=auto` (`conf/seeds/auto.yaml`) selects the sweeper `hydra/sweeper=seeds`",
        "(`hydra_plugins/ddqn_stability/seeds_sweeper.py`). It runs the grid (the preset's `hydra.sweeper.params` "
        "and the command's sweeps, as Hydra's basic sweeper would, without the seed axis: the sweeper owns the "
        "seeds) at seeds 0–9, looks at the paper's two claims, then runs seeds 10–19, and so on, until both claims "
        "are decided or the cap is reached. Each look's decisions are logged (`seeds=auto, look 3 of 10 at 30 "
        "seeds: ...`).",
        "",
        "| key | default | meaning |",
        "|---|---|---|",
        "| `hydra.sweeper.seeds.batch` | 10 | seeds added at each look |",
        "| `hydra.sweeper.seeds.cap` | 100 | seeds at most; a multiple of `batch` |",
        "| `hydra.sweeper.seeds.alpha` | 0.05 | family-wise error rate over both claims and every look (α / 2 each) |",
        "| `hydra.sweeper.seeds.spending` | `pocock` | alpha spending over the looks: `pocock` (even: stops "
        "early on a clear effect), `obrien_fleming` (little at the first looks, nearly the fixed-sample level at the "
        "cap), or `bonferroni` (α / K per look) |",
        "| `hydra.callbacks.sweep.margins.*` | "
        f"{margins} | each metric's equivalence margin, the report's too (`conf/margins/default.yaml`) |",
        "",
        "A bad key (a batch that does not divide the cap, an alpha outside (0, 1), an unknown spending) fails before "
        "any run exists. A fixed `seed=` on the command line is an error.",
        "",
        "**One sweep, resumable.** Every batch runs in the same sweep (one MLflow sweep run; its job runs are its "
        "children). A rerun of the same command reopens that sweep, skips every FINISHED job of every batch (`0 to "
        "train`), and looks again in the same order to the same decisions, so an interrupted sweep goes on where "
        "it stopped.",
        "",
        "## What is decided, and how",
        "",
        "Each look computes the report's own statistics on the seeds so far, with the seed as the unit "
        "([analysis.md](analysis.md#statistics)): claim 1's two parts are ω² minibatch − ω² capacity (s_conv per "
        "run; s_exp per setup over all pairs of seeds) with the seed jackknife's standard error; claim 2's six "
        "parts are paired t-tests over seeds of minibatch 10 against 50, 100 and 150 (s_conv at capacity 500; "
        "s_exp per capacity, with the jackknife's standard error). A diverged run counts at each metric's worst "
        "value, as in the fixed report.",
        "",
        "Each part gets **repeated confidence bounds** (Jennison and Turnbull 2000, ch. 9): at look k, the estimate "
        "minus (plus) the t quantile of look k's one-sided nominal level times its standard error. The nominal "
        "levels come from one-sided group-sequential boundaries (Lan-DeMets spending over the K = cap / batch "
        "planned looks, information fraction = seeds / cap; computed by numerical integration, checked against "
        "gsDesign's published boundaries), so that a bound crosses the true effect at any look with chance at "
        "most its level. Per claim, with α / 2 = 0.025 each:",
        "",
        "- a part is **in favour** once its lower bound (at one-sided 0.025) is above 0;",
        "- **against** once its upper bound (at one-sided 0.025 / H, H parts in the claim) is below 0;",
        "- **equivalent** once both bounds lie within ± its metric's margin: no difference larger than the margin "
        "(two one-sided tests). This is the futility stop: a claim without an effect ends instead of running to "
        "the cap;",
        "- the claim is **supported** once every part is in favour (an intersection-union test), **not supported** "
        "once one part is against or equivalent; else it is open.",
        "",
        'A wrong "supported" needs a part whose effect is at most 0 to have its lower bound above 0: chance at '
        "most 0.025. A wrong \"not supported\" (every part's effect at least its margin) needs some part's upper "
        "bound below its effect: chance at most H × 0.025 / H. Each claim is wrong with chance at most 0.025 "
        "however the looks fall, and the two claims together at most 0.05. The sweep stops once both claims are "
        "decided; a part its claim no longer needs stays open. Holm-type passing on of α between the parts was not "
        "used: a part decided correctly can still hold a true null (an equivalence rejects |effect| ≥ margin, not "
        "effect = 0), and passing its α on then breaks the bound.",
        "",
        "What is not covered:",
        "",
        "- **The parts one by one.** The bound is on each claim's verdict. A part's own \"in favour\" holds at "
        "0.025 on its own, not jointly with the other parts, as in the fixed report.",
        "- **The estimated standard error.** The boundaries are those of a known variance; each look takes the t "
        "quantile of the boundary's nominal level on its degrees of freedom, the usual approximation (Jennison and "
        "Turnbull, ch. 11). Claim 1's ω² difference is not a mean, and its jackknife standard error makes the "
        "bound approximate too: the simulation below checks means.",
        "- **Inference after stopping, exactly.** The stage-wise p and the median-unbiased estimate (below) order "
        "the outcomes by the part's own boundary only: the other stops (equivalence, against, another part or "
        "claim deciding) are taken as non-binding. Where those stops end the looks, the estimate keeps some bias; "
        "the simulation below measures it.",
        "- **What the command did here**: [seeds.md](seeds.md#seeds-added-until-decided-seedsauto-at-50-episodes) "
        "runs `python -m src.train experiment=paper_grid seeds=auto` and gives its decisions.",
        "",
        *simulated,
        "## Inference after stopping",
        "",
        "Once the looks stop, the estimate at the decision is biased away from 0: a look stops where an estimate "
        "happens to be large, most at the first looks. The report gives each part two more numbers "
        "(`src.analysis.sequential.after_stopping`; Jennison and Turnbull 2000, 8.4-8.5), beside its repeated "
        "bounds:",
        "",
        "- the **stage-wise p**: the one-sided p-value in the direction of the outcome (against: below 0; else "
        "above 0). Outcomes are ordered by the look that stopped them, earlier being more extreme, then by the "
        "statistic at that look; the p is the chance under no effect of an outcome at least as extreme. It "
        "depends only on the looks made, not on those planned after them;",
        "- the **median-unbiased estimate**: the effect under which the observed outcome is the median of that "
        "ordering;",
        "- a claim's p is its parts' largest (the intersection-union test's); a claim has no estimate.",
        "",
        "At the first look both are the fixed-sample one-sided p and the estimate. The boundary is the part's own "
        "one-sided one (the lower bound's, at α / 2; for a part decided against, the upper bound's at α / 2 / H, "
        "mirrored), with the statistic on the z scale as the bounds take it. `tests/test_sequential.py` checks "
        "the tail against the bivariate normal at two looks, and by simulation that with known variance the "
        "stage-wise p is uniform and the estimate median-unbiased. The report's own verdicts table on a "
        "`seeds=auto` sweep recomputes every verdict on all the seeds that ran, as if their number had been fixed "
        "in advance: it corroborates these and does not replace them.",
        "",
        *after_simulated,
        *after,
        f"## Seeds used: `seeds=auto` replayed on {orders} orders of the 100-seed grids",
        "",
        "Each order is a random permutation of the grid's 100 seeds; the replay takes the first 10, 20, ... of them "
        "as the looks would, from the stored runs (no training), under each spending.",
        "",
        *sections,
    ]
    return write_document(out / "seeds_auto.md", doc, time.perf_counter() - start)
