"""The sequential looks of ``seeds=auto``: group-sequential boundaries, repeated confidence bounds, the claims'
decisions on hand-made panels, and their error rates by simulation, futility stops included."""

import numpy as np
import pandas as pd
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats

from src.analysis.panel import Panel
from src.analysis.sequential import (
    CLAIM_2,
    OPEN,
    Decision,
    Plan,
    after_stopping,
    boundaries,
    claim_looks,
    decide,
    finished,
    look_counts,
    nominal_levels,
    paired_decision,
    repeated_bounds,
    spent,
    stagewise_at,
    stagewise_tail,
)
from src.analysis.verdicts import BATCH, CAPACITY, CLAIM_1, paper_claims


def test_one_look_is_the_fixed_sample_test():
    for spending in ("obrien_fleming", "pocock", "bonferroni"):
        assert boundaries(0.05, (1.0,), spending) == pytest.approx((stats.norm.isf(0.025),))


def test_bonferroni_spends_alpha_over_k_per_look():
    assert nominal_levels(0.05, (0.25, 0.5, 0.75, 1.0), "bonferroni") == pytest.approx([0.0125] * 4)


def test_obrien_fleming_first_boundary_and_the_canonical_joint_distribution():
    # t = (1/2, 1): alpha(1/2) = 2 - 2 Phi(1.96 sqrt 2), so c_1 = 1.96 sqrt 2; then c_2 makes the total 0.05
    c1, c2 = boundaries(0.05, (0.5, 1.0), "obrien_fleming")
    assert c1 == pytest.approx(stats.norm.isf(0.025) * np.sqrt(2), rel=1e-9)
    corr = np.sqrt(0.5)  # Cov(Z_1, Z_2) = sqrt(t_1 / t_2)
    inside = stats.multivariate_normal([0, 0], [[1, corr], [corr, 1]]).cdf(
        [c1, c2], lower_limit=[-c1, -c2], rng=np.random.default_rng(0)
    )
    assert 1 - inside == pytest.approx(0.05, abs=2e-4)
    # Jennison and Turnbull's table for K = 3 equal looks, Lan-DeMets O'Brien-Fleming: 3.39, 2.41, 2.02
    assert boundaries(0.05, (1 / 3, 2 / 3, 1.0), "obrien_fleming") == pytest.approx((3.395, 2.407, 2.015), abs=2e-3)


def test_pocock_spending_and_bad_fractions():
    assert spent(0.05, np.array([1.0]), "pocock") == pytest.approx([0.05])
    assert boundaries(0.05, (0.5, 1.0), "pocock")[0] == pytest.approx(
        stats.norm.isf(0.05 * np.log1p(0.5 * (np.e - 1)) / 2)
    )
    with pytest.raises(ValueError, match="increase to 1"):
        boundaries(0.05, (0.5, 0.4, 1.0), "pocock")


def test_one_sided_boundaries_spend_their_alpha_on_one_side():
    assert boundaries(0.025, (1.0,), "obrien_fleming", sides=1) == pytest.approx((stats.norm.isf(0.025),))
    assert nominal_levels(0.02, (0.5, 1.0), "bonferroni", sides=1) == pytest.approx([0.01, 0.01])
    c1, c2 = boundaries(0.025, (0.5, 1.0), "obrien_fleming", sides=1)
    assert c1 == pytest.approx(stats.norm.isf(spent(0.025, np.array([0.5]), "obrien_fleming")[0]), rel=1e-9)
    corr = np.sqrt(0.5)  # P(Z_1 >= c_1 or Z_2 >= c_2) = alpha under the canonical joint distribution
    below = stats.multivariate_normal([0, 0], [[1, corr], [corr, 1]]).cdf([c1, c2], rng=np.random.default_rng(0))
    assert 1 - below == pytest.approx(0.025, abs=2e-4)
    # gsDesign's one-sided Lan-DeMets O'Brien-Fleming design, K = 3 equal looks, alpha 0.025: 3.710, 2.511, 1.993
    assert boundaries(0.025, (1 / 3, 2 / 3, 1.0), "obrien_fleming", sides=1) == pytest.approx(
        (3.7103, 2.5114, 1.9930), abs=2e-3
    )
    with pytest.raises(ValueError, match="1 or 2 sides"):
        boundaries(0.05, (1.0,), "pocock", sides=3)


def test_the_stagewise_p_at_a_boundary_is_the_alpha_spent_by_that_look():
    fractions = Plan().fractions
    for spending in ("pocock", "obrien_fleming"):
        c = boundaries(0.025, fractions, spending, sides=1)
        for look in (0, 3, 9):
            assert stagewise_tail(0.025, fractions, spending, look, c[look]) == pytest.approx(
                spent(0.025, np.array(fractions), spending)[look], rel=1e-6
            )


def test_the_stagewise_tail_of_two_looks_by_the_bivariate_normal():
    # looks at t = 1/2, 1: Z_1, Z_2 jointly normal with correlation sqrt(1/2), means drift sqrt(t); stopped at the
    # second look with z: P(Z_1 >= c_1) + P(Z_1 < c_1, Z_2 >= z)
    fractions, rho = (0.5, 1.0), np.sqrt(0.5)
    c1 = boundaries(0.025, fractions, "pocock", sides=1)[0]
    for drift, z in ((0.0, 1.2), (0.0, 2.5), (2.0, 1.2), (-1.0, 0.3)):
        a, b = c1 - drift * np.sqrt(0.5), z - drift
        both_below = stats.multivariate_normal([0, 0], [[1, rho], [rho, 1]]).cdf([a, b])
        hand = stats.norm.sf(a) + stats.norm.cdf(a) - both_below
        assert stagewise_tail(0.025, fractions, "pocock", 1, z, drift) == pytest.approx(hand, abs=1e-6)


def test_after_stopping_at_the_first_look_is_the_fixed_sample_test():
    p, median = after_stopping(0.5, 0.2, 9, 0, Plan(), 0.025)
    assert p == pytest.approx(stats.t.sf(2.5, 9)) and median == pytest.approx(0.5)
    assert np.isnan(after_stopping(0.5, 0.2, 0, 3, Plan(), 0.025)).all()  # no df, no test
    # later looks: a p above the fixed one (earlier looks spent some alpha), an effect drawn towards 0
    p, median = after_stopping(0.5, 0.2, 9, 5, Plan(), 0.025)
    assert stats.t.sf(2.5, 9) < p < 0.05 and 0.4 < median < 0.5
    assert stagewise_at(median, 0.5, 0.2, 9, 5, Plan(), 0.025) == pytest.approx(0.5)
    # a t statistic far in a tail (a tiny se): finite, with the first look's p of the t distribution's far tail
    p, median = after_stopping(1.0, 1e-6, 9, 0, Plan(), 0.025)
    assert p == pytest.approx(stats.t.sf(1e6, 9)) and median == pytest.approx(1.0)
    for estimate in (1.0, -1.0):
        for look in (4, 9):
            p, median = after_stopping(estimate, 1e-6, 9, look, Plan(), 0.025)
            assert 0 <= p <= 1 and np.isfinite(median) and np.sign(median) == estimate


@given(
    look=st.integers(0, 9),
    estimate=st.floats(-1.0, 2.0),
    step=st.floats(0.01, 1.0),
    df=st.integers(2, 99),
    spending=st.sampled_from(["pocock", "obrien_fleming", "bonferroni"]),
)
def test_a_larger_estimate_has_a_smaller_stagewise_p_and_a_larger_median_unbiased_effect(
    look, estimate, step, df, spending
):
    plan = Plan(spending=spending)
    p, median = after_stopping(estimate, 0.2, df, look, plan, 0.025)
    p_more, median_more = after_stopping(estimate + step, 0.2, df, look, plan, 0.025)
    assert 0 <= p_more <= p <= 1 and median_more > median


@pytest.mark.parametrize("spending", ["pocock", "obrien_fleming"])
def test_after_stopping_the_p_is_uniform_and_the_estimate_median_unbiased(spending):
    # Brownian motion with drift d at the plan's looks, stopped where the one-sided boundary is crossed, else at
    # the cap: the stage-wise tail at the true d is uniform (at d = 0 it is the p-value), so P(median-unbiased
    # effect >= d) = P(tail <= 1/2) = 1/2; the naive estimate is biased away from 0 once early stops are common
    plan, replicates = Plan(spending=spending), 20000
    t, c = np.array(plan.fractions), np.array(boundaries(0.025, plan.fractions, spending, sides=1))
    rng = np.random.default_rng(3)
    for drift in (0.0, 2.0, 3.5):
        steps = np.diff(t, prepend=0.0)
        z_path = np.cumsum(rng.standard_normal((replicates, len(t))) * np.sqrt(steps) + drift * steps, 1) / np.sqrt(t)
        crossed = z_path >= c
        look = np.where(crossed.any(1), crossed.argmax(1), len(t) - 1)
        z = z_path[np.arange(replicates), look]
        tail = np.empty(replicates)
        for k in np.unique(look):
            tail[look == k] = stagewise_tail(0.025, plan.fractions, spending, k, z[look == k], drift)
        for u in (0.025, 0.1, 0.5, 0.9):
            assert np.mean(tail <= u) == pytest.approx(u, abs=4 * np.sqrt(u * (1 - u) / replicates))
        if drift == 3.5:
            assert np.mean(z / np.sqrt(t[look]) > drift) > 0.55  # the naive estimate: not median-unbiased


def test_plan_checks_its_keys():
    assert Plan().looks == 10 and Plan(batch=3, cap=9).seeds_at(2) == 6
    assert Plan(batch=3, cap=9).fractions == pytest.approx((1 / 3, 2 / 3, 1.0))
    for bad in ({"batch": 3, "cap": 10}, {"batch": 1}, {"alpha": 1.5}, {"spending": "linear"}):
        with pytest.raises(ValueError, match="seeds:"):
            Plan(**bad)


def test_look_counts_hold_each_orders_first_seeds():
    counts = look_counts(np.array([[2, 0, 1, 3], [3, 2, 1, 0]]), Plan(batch=2, cap=4), 2)
    assert counts.tolist() == [[1, 0, 1, 0], [1, 1, 1, 1], [0, 0, 1, 1], [1, 1, 1, 1]]


def test_repeated_bounds_by_hand():
    plan = Plan(batch=5, cap=10, spending="bonferroni")  # one-sided alpha / 2 per look
    estimate, se, df = np.array([[0.5, 0.4]]), np.array([[0.2, 0.1]]), np.array([[4.0, 9.0]])
    low, high = repeated_bounds(estimate, se, df, plan, 0.05, 0.01)
    assert low.ravel() == pytest.approx([0.5 - stats.t.isf(0.025, 4) * 0.2, 0.4 - stats.t.isf(0.025, 9) * 0.1])
    assert high.ravel() == pytest.approx([0.5 + stats.t.isf(0.005, 4) * 0.2, 0.4 + stats.t.isf(0.005, 9) * 0.1])
    low, _ = repeated_bounds(estimate, se, np.array([[0.0, 9.0]]), plan, 0.05, 0.01)
    assert np.isnan(low[0, 0])  # no df: no bound, no decision


def _part(estimate, low_se=0.01, df=9.0, margin=0.1):
    estimate = np.atleast_2d(np.asarray(estimate, dtype=float))
    return estimate, np.full_like(estimate, low_se), np.full_like(estimate, df), margin


def test_a_claim_is_decided_by_its_parts():
    plan = Plan(batch=10, cap=30, alpha=0.05, spending="pocock")
    # both parts clearly positive from look 2: supported at look 2 (index 1)
    code, first, claim, at = claim_looks([_part([0.0, 1.0, 1.0], margin=0.001), _part([1.0, 1.0, 1.0])], plan)
    assert code.ravel().tolist() == [1, 1] and first.ravel().tolist() == [1, 0]
    assert claim.tolist() == [1] and at.tolist() == [1]
    # one part clearly negative at look 1: not supported at once, whatever the others do later
    _, _, claim, at = claim_looks([_part([-1.0, 0.0, 0.0]), _part([0.0, 1.0, 1.0], margin=0.001)], plan)
    assert claim.tolist() == [2] and at.tolist() == [0]
    # a part within its margin, tightly: equivalent, so the claim is not supported
    code, _, claim, at = claim_looks([_part([0.0, 0.0, 0.0], margin=0.5), _part([1.0, 1.0, 1.0])], plan)
    assert code[0].tolist() == [3] and claim.tolist() == [2] and at.tolist() == [0]
    # neither: open
    code, first, claim, at = claim_looks([_part([0.01, 0.01, 0.01], margin=0.001)], plan)
    assert code.tolist() == [[0]] and first.tolist() == [[-1]] and claim.tolist() == [0] and at.tolist() == [-1]


def _simulated_claim(effects, n_replicates, plan, margin, rng):
    """A claim of len(effects) parts, each the mean of per-seed N(effect, 1) scores, looked at plan's looks."""
    looks = np.arange(1, plan.looks + 1) * plan.batch
    parts = []
    for effect in effects:
        x = rng.standard_normal((n_replicates, plan.cap)) + effect
        total, squares = np.cumsum(x, axis=1), np.cumsum(x**2, axis=1)
        n = looks[None, :]
        mean = total[:, looks - 1] / n
        sd = np.sqrt((squares[:, looks - 1] - n * mean**2) / (n - 1))
        parts.append((mean, sd / np.sqrt(n), np.broadcast_to(n - 1.0, mean.shape), margin))
    return claim_looks(parts, plan)


@pytest.mark.parametrize("spending", ["obrien_fleming", "pocock", "bonferroni"])
def test_each_claim_keeps_its_error_rate_over_every_look(spending):
    # alpha / 2 per claim, 10 looks of 5 seeds, 20,000 seeded replicates: <= alpha / 2 + 3 Monte-Carlo SE
    plan, margin, replicates = Plan(batch=5, cap=50, alpha=0.05, spending=spending), 0.3, 20000
    rng = np.random.default_rng(1)
    slack = 3 * np.sqrt(0.025 * 0.975 / replicates)
    # the least favourable false claim: one part with no effect, the others certain
    _, _, claim, _ = _simulated_claim([0.0, 5.0, 5.0], replicates, plan, margin, rng)
    wrong = np.mean(claim == 1)
    assert wrong <= 0.025 + slack and wrong >= 0.025 / 4  # and not vacuous
    # the least favourable true claim: every part's effect exactly its margin
    _, _, claim, _ = _simulated_claim([margin] * 3, replicates, plan, margin, rng)
    assert np.mean(claim == 2) <= 0.025 + slack


def test_a_claim_without_effects_stops_before_the_cap():
    # every part null: the futility (equivalence) stop ends the claim "not supported" well before the cap
    plan = Plan(batch=10, cap=100, alpha=0.05)
    code, _, claim, at = _simulated_claim([0.0, 0.0], 4000, plan, 0.5, np.random.default_rng(2))
    assert np.mean(claim == 2) > 0.99 and np.mean(claim == 1) < 0.025
    assert np.mean(code == 3) > 0.95  # by equivalence, mostly
    assert np.mean(at + 1) * plan.batch < 60


def test_claims_and_stopping():
    yes = Decision(CLAIM_1, "supported", 20, 0.1, 0.05, 0.2, "")
    still = Decision(CLAIM_2, OPEN, None, 0.0, np.nan, np.nan, "")
    part = Decision("claim 2: s_conv, minibatch 10 vs 50 (at capacity 500, per seed)", OPEN, None, 0, 0, 0, "")
    plan = Plan(batch=3, cap=9)
    assert not finished([yes, still], 6, plan) and finished([yes, still], 9, plan)
    assert finished([yes, part], 3, plan) and not finished([still, part], 3, plan)  # a part alone stops nothing
    assert finished([], 3, plan)  # a grid without the paper's claims has nothing to wait for


def panel(s_conv: np.ndarray, pairwise: np.ndarray, capacities=(500, 1000), batches=(10, 50)) -> Panel:
    """A capacities x batches panel from per-setup arrays (setups in capacity-major order)."""
    setups = pd.DataFrame([{"setup": f"{c}-{b}", CAPACITY: str(c), BATCH: str(b)} for c in capacities for b in batches])
    m = s_conv.shape[1]
    return Panel(setups, np.arange(m), {"convergence_stability": s_conv}, pairwise)


def test_decide_a_clear_effect_on_a_hand_made_panel():
    # minibatch 10 is steadier at every capacity and seed, by far: claim 2's parts are decided at the first look
    # whose t quantiles are finite, and the claim with them
    rng = np.random.default_rng(0)
    m = 12
    s_conv = np.stack(
        [
            0.9 + 0.01 * rng.standard_normal(m) if b == 10 else 0.3 + 0.01 * rng.standard_normal(m)
            for _ in (500, 1000)
            for b in (10, 50)
        ]
    )
    pairwise = np.full((4, m, m), np.nan)
    for i in range(4):
        values = (0.8 if i % 2 == 0 else 0.2) + 0.01 * rng.standard_normal((m, m))
        pairwise[i] = (values + values.T) / 2
        np.fill_diagonal(pairwise[i], np.nan)
    plan = Plan(batch=4, cap=12, alpha=0.2)
    found = {d.key: d for d in decide(panel(s_conv, pairwise), plan)}
    s_conv_key = "claim 2: s_conv, minibatch 10 vs 50 (at capacity 500, per seed)"
    assert found[s_conv_key].outcome == "10 more stable" and found[s_conv_key].seeds == 4
    assert found[s_conv_key].low > 0 and found[s_conv_key].low < found[s_conv_key].estimate < found[s_conv_key].high
    assert found["claim 2: s_exp, minibatch 10 vs 50 (per capacity)"].outcome == "10 more stable"
    assert found[CLAIM_2].outcome == "supported" and found[CLAIM_2].seeds == 4
    # the same panel with fewer seeds decides the same way as far as it goes: looks never see later seeds
    early = {d.key: d for d in decide(panel(s_conv[:, :8], pairwise[:, :8, :8]), plan)}
    for key, d in early.items():
        if d.decided:
            assert found[key].outcome == d.outcome and found[key].seeds == d.seeds


def test_the_report_columns_and_section():
    from src.analysis.sequential import sequential_columns, sequential_section

    table = pd.DataFrame({"verdict": [CLAIM_1, CLAIM_2], "outcome": ["supported"] * 2})
    key = "claim 2: s_conv, minibatch 10 vs 50 (at capacity 500, per seed)"
    waiting = "claim 2: s_exp, minibatch 10 vs 50 (per capacity)"
    decisions = [
        Decision(CLAIM_1, "supported", 20, 0.1, np.nan, np.nan, "its parts"),
        Decision(CLAIM_2, OPEN, None, -0.01, np.nan, np.nan, "its parts"),
        Decision(key, "10 more stable", 30, 0.02, 0.01, 0.03, "A", 0.01, 0.004, 0.0185),
        Decision(waiting, OPEN, None, 0.004, -0.001, 0.012, "A", 0.01),
    ]
    out = sequential_columns(table, decisions)
    assert list(out["verdict"])[2] == decisions[2].key  # a decision without a fixed-sample row gets its own
    assert list(out["sequential"]) == ["supported", OPEN, "10 more stable", OPEN]
    decided_at = out["decided_at_seeds"].astype(object).where(out["decided_at_seeds"].notna(), None)
    assert list(decided_at) == [20, None, 30, None]
    text = "\n".join(sequential_section(decisions, Plan(batch=10, cap=40), 40))
    assert f"| {CLAIM_1} | supported | 20 | 0.1000 | – |" in text
    assert f"| {CLAIM_2} | open at the cap (40 seeds): 1 part open, none against | – |" in text
    reason = "its bounds contain 0 (no effect shown) and reach beyond ±0.01 (no equivalence)"
    assert f"| {waiting} | open at the cap (40 seeds): {reason} | – | 0.0040 | [-0.0010, 0.0120] |" in text
    assert f"| {key} | 10 more stable | 30 | 0.0200 | [0.0100, 0.0300] | 0.0185 | 0.004 |" in text
    assert list(out["median_unbiased"].isna()) == [True, True, False, True] and out["stagewise_p"][2] == 0.004
    assert "the cap of 40 seeds was reached" in text
    assert "open at 30 seeds" in "\n".join(sequential_section(decisions, Plan(batch=10, cap=40), 30))


def test_the_seeds_auto_document_replays_orders_against_the_full_verdicts():
    from src.documents.seeds_auto import agreement, replay_section, settled_at, simulation_section
    from tests.test_replication import _grid

    panel = Panel.from_jobs(_grid(3.0, 20, np.random.default_rng(5)), 0.0, 200.0)
    shares = agreement(panel, 10)
    assert set(shares) == {v.key for v in paper_claims(panel, panel.observed())}
    assert all(share in (0.0, 0.5, 1.0) for share in shares.values())  # 2 disjoint sets of 10
    # settled at n: the smallest n of at least two disjoint sets at which 80 % of them agree
    key = "claim 2: s_conv, minibatch 10 vs 50 (at capacity 500, per seed)"
    n = settled_at(panel)[key]
    assert n in (5, 10) and agreement(panel, n)[key] >= 0.8 and (n == 5 or agreement(panel, 5)[key] < 0.8)
    orders = np.stack([np.random.default_rng(k).permutation(20) for k in range(6)])
    text = "\n".join(replay_section("50", panel, orders))
    rows = [line for line in text.splitlines() if line.startswith(f"| {CLAIM_2} |")]
    assert len(rows) == 3  # one per spending
    assert all(round(float(row.split(" | ")[4].rstrip("%")) * 6 / 100, 3).is_integer() for row in rows)  # k of 6
    simulated = "\n".join(simulation_section(np.random.default_rng(0), replicates=4000))
    worst = [line for line in simulated.splitlines() if line.startswith("| false claim, least favourable")]
    assert len(worst) == 3 and all(float(line.split(" | ")[2]) <= 0.025 + 3 * 0.0025 for line in worst)
    # after stopping: the median-unbiased estimate removes the naive one's bias where the claim's own looks stop
    from src.documents.seeds_auto import after_replay_section, after_simulation_section

    after = "\n".join(after_simulation_section(np.random.default_rng(1), replicates=2000)).splitlines()
    at_margin = [line.split(" | ") for line in after if line.startswith("| true claim, least favourable")]
    assert len(at_margin) == 3
    for cells in at_margin:
        naive, median = (float(cells[k].rstrip("%")) / 100 for k in (2, 3))
        assert naive > 0.55 and abs(median - 0.5) < 0.05
    nulls = [line.split(" | ") for line in after if line.startswith("| no effect anywhere")]
    assert len(nulls) == 3 and all(float(cells[4]) <= 0.025 + 3 * 0.0035 for cells in nulls)
    replayed = "\n".join(after_replay_section("50", panel, orders))
    assert f"| {key} |" in replayed and f"| {CLAIM_2} |" not in replayed  # parts only


def test_a_paired_decision_by_hand():
    """At its deciding look the difference is the seeds' mean, its bounds the t quantile of the look's nominal
    level times the paired t-test's standard error; a clear effect decides at the first look, either way."""
    plan = Plan(batch=5, cap=20)
    rng = np.random.default_rng(3)
    d = rng.normal(1.0, 0.2, 20)
    found = paired_decision("x", d, plan, margin=0.1)
    q = stats.t.isf(nominal_levels(0.025, plan.fractions, "pocock", sides=1)[0], 4)
    se = d[:5].std(ddof=1) / np.sqrt(5)
    assert (found.outcome, found.seeds) == ("more", 5)
    assert (found.estimate, found.low, found.high) == pytest.approx((d[:5].mean(), d[:5].mean() - q * se,
                                                                    d[:5].mean() + q * se))  # fmt: skip
    assert found.median_unbiased == pytest.approx(found.estimate)  # at the first look: the fixed-sample estimate
    assert found.p == pytest.approx(stats.ttest_1samp(d[:5], 0.0, alternative="greater").pvalue, rel=1e-6)
    assert paired_decision("x", -d, plan, 0.1).outcome == "less"
    near = rng.normal(0.0, 0.01, 20)
    assert paired_decision("x", near, plan, margin=0.5).outcome == "equivalent"
    noise = rng.normal(0.0, 1.0, 13)
    still = paired_decision("x", noise, plan, margin=1e-6)  # 2 looks: the last 3 seeds wait for their batch
    assert still.outcome == OPEN and still.seeds is None and still.estimate == pytest.approx(noise[:10].mean())
    with pytest.raises(ValueError, match="first batch of 5 seeds"):
        paired_decision("x", d[:4], plan, 0.1)


def test_a_paired_decision_keeps_its_error_over_the_looks():
    """No difference: "more" or "less" at most alpha of the time over 10 looks (300 seeded replicates: within 3
    Monte-Carlo SE), where a fixed-sample test at every look would err about 4 times as often."""
    plan, rng = Plan(batch=5, cap=50, alpha=0.05), np.random.default_rng(4)
    wrong = np.mean([paired_decision("x", rng.normal(0, 1, 50), plan, 0.0).outcome in ("more", "less")
                     for _ in range(300)])  # fmt: skip
    assert wrong <= 0.05 + 3 * np.sqrt(0.05 * 0.95 / 300)
