"""The sequential looks of ``seeds=auto``: group-sequential boundaries, t-tests and AdaStop, their decisions on
hand-made panels, and their error rates under the null by simulation."""

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from src.analysis.panel import Panel
from src.analysis.sequential import (
    CLAIM_1_PARTS,
    CLAIM_2,
    OPEN,
    Decision,
    Plan,
    _combined,
    adastop_decisions,
    boundaries,
    decide,
    finished,
    nominal_levels,
    sequential_t,
    spent,
    unit_test_looks,
)
from src.analysis.verdicts import BATCH, CAPACITY, CLAIM_1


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


def test_sequential_t_by_hand():
    # look 1: [1, 2], t = 3 on 1 df, p = 0.205 > 0.01; look 2: [1, 2, 3, 4], t = 3.873 on 3 df, p = 0.0305 < 0.5
    at, estimate = sequential_t(np.array([1.0, 2, 3, 4]), [2, 4], np.array([0.01, 0.5]))
    assert at == 1 and estimate == pytest.approx(2.5)
    at, estimate = sequential_t(np.array([1.0, 2, 3, 4]), [2, 4], np.array([0.01, 0.01]))
    assert at == -1 and estimate == pytest.approx(2.5)  # open: the mean at the last look
    at, estimate = sequential_t(np.array([-1.0, -2, 30, 40]), [2, 4], np.array([0.3, 0.01]))
    assert at == 0 and estimate == pytest.approx(-1.5)  # decided at look 1: its estimate stays


def test_plan_checks_its_keys():
    assert Plan().looks == 10 and Plan(batch=3, cap=9).seeds_at(2) == 6
    for bad in ({"batch": 3, "cap": 10}, {"batch": 1}, {"alpha": 1.5}, {"spending": "linear"}):
        with pytest.raises(ValueError, match="seeds:"):
            Plan(**bad)
    assert unit_test_looks(Plan(batch=3, cap=9), 2) == ([2, 3], [3, 4])  # pairs: 1 at look 1 is too few


def test_claims_from_their_parts():
    yes = Decision("a", "yes", 20, 0.1, "")
    late = Decision("b", "yes", 40, 0.2, "")
    no = Decision("c", "no", 30, -0.1, "")
    still = Decision("d", OPEN, None, 0.0, "")
    assert _combined("k", [yes, late], "yes", "supported", "not supported", "").seeds == 40
    assert _combined("k", [yes, no, still], "yes", "supported", "not supported", "").outcome == "not supported"
    assert _combined("k", [yes, still], "yes", "supported", "not supported", "").outcome == OPEN
    plan = Plan(batch=3, cap=9)
    assert not finished([yes, still], 6, plan) and finished([yes, still], 9, plan) and finished([yes], 3, plan)


def panel(s_conv: np.ndarray, pairwise: np.ndarray, capacities=(500, 1000), batches=(10, 50)) -> Panel:
    """A capacities x batches panel from per-setup arrays (setups in capacity-major order)."""
    setups = pd.DataFrame([{"setup": f"{c}-{b}", CAPACITY: str(c), BATCH: str(b)} for c in capacities for b in batches])
    m = s_conv.shape[1]
    return Panel(setups, np.arange(m), {"convergence_stability": s_conv}, pairwise)


def test_decide_a_clear_effect_on_a_hand_made_panel():
    # minibatch 10 is steadier at every capacity and seed, by far: every claim 2 part is decided at the first look
    # that tests it (AdaStop at 6 seeds: minibatch 10's scores all exceed 50's); pairs of seeds need 2 pairs (look 2)
    rng = np.random.default_rng(0)
    m = 9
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
    plan = Plan(batch=3, cap=9, permutations=200, alpha=0.2)
    found = {d.key: d for d in decide(panel(s_conv, pairwise), plan)}
    s_conv_key = "claim 2: s_conv, minibatch 10 vs 50 (at capacity 500, per seed)"
    assert found[s_conv_key].outcome == "10 more stable" and found[s_conv_key].seeds in (3, 6)
    assert found["claim 2: s_exp, minibatch 10 vs 50 (per capacity)"].outcome == "10 more stable"
    assert found[CLAIM_2].outcome == "supported"
    assert found[CLAIM_2].seeds == max(found[k].seeds for k in found if k.startswith("claim 2:"))
    # minibatch explains nearly all the variance of s_conv within a seed: claim 1's s_conv part holds
    assert found[CLAIM_1_PARTS["s_conv per run"]].outcome == "yes"
    assert found[CLAIM_1].outcome in ("supported", OPEN)
    # the same panel with fewer seeds decides the same way as far as it goes: looks never see later seeds
    early = {d.key: d for d in decide(panel(s_conv[:, :6], pairwise[:, :6, :6]), plan)}
    for key, d in early.items():
        if d.decided:
            assert found[key].outcome == d.outcome and found[key].seeds == d.seeds


def test_adastop_needs_every_score():
    scores = np.ones((2, 6))
    scores[1, 2] = np.nan
    with pytest.raises(ValueError, match="AdaStop needs every seed"):
        adastop_decisions(Plan(batch=3, cap=6, permutations=20), 0.05, [10, 50], scores, 1)


@pytest.mark.parametrize("spending", ["obrien_fleming", "pocock", "bonferroni"])
def test_the_group_sequential_t_tests_keep_the_family_wise_error_under_the_null(spending):
    # 4 hypotheses at alpha / 4 each, 10 looks of 5 units (the paper grid's pairs of seeds at batch 10), 10,000
    # seeded replicates of scores with mean 0: P(any hypothesis decided at any look) <= alpha + 3 Monte-Carlo SE
    alpha, hypotheses, replicates = 0.05, 4, 10000
    plan = Plan(batch=10, cap=100, alpha=alpha, spending=spending)
    _, units = unit_test_looks(plan, 2)
    levels = nominal_levels(alpha / hypotheses, tuple(n / units[-1] for n in units), spending)
    rng = np.random.default_rng(1)
    scores = rng.standard_t(5, size=(replicates, hypotheses, units[-1]))  # heavier tails than normal
    at, _ = sequential_t(scores, units, levels)
    rate = np.mean((at >= 0).any(axis=1))
    slack = 3 * np.sqrt(alpha * (1 - alpha) / replicates)
    assert rate <= alpha + slack
    assert rate >= alpha / 3  # not vacuous: the looks spend a good share of the error they may
    # and with an effect, they decide, mostly in its direction
    at, estimate = sequential_t(scores[:2000] + 0.8, units, levels)
    assert np.mean(at >= 0) > 0.8 and np.mean(estimate[at >= 0] > 0) > 0.99


@pytest.mark.slow
def test_adastop_keeps_its_error_rate_under_the_null():
    # claim 2's AdaStop comparisons (10 vs two other sizes) on scores with no difference: 150 seeded sweeps of 3
    # looks of 5 seeds, B = 200 permutations, alpha 0.1: rejection rate <= alpha + 3 Monte-Carlo SE
    alpha, replicates = 0.1, 150
    rng = np.random.default_rng(2)
    rejected = 0
    for r in range(replicates):
        plan = Plan(batch=5, cap=15, permutations=200, seed=r)
        found = adastop_decisions(plan, alpha, [10, 50, 100], rng.normal(size=(3, 15)), 3)
        rejected += any(d.decided for d in found)
    assert rejected / replicates <= alpha + 3 * np.sqrt(alpha * (1 - alpha) / replicates)


def test_the_report_columns_and_section():
    from src.analysis.sequential import sequential_columns, sequential_section

    table = pd.DataFrame({"verdict": [CLAIM_1, CLAIM_2], "outcome": ["supported"] * 2})
    decisions = [
        Decision(CLAIM_1, "supported", 20, 0.1, "its parts"),
        Decision(CLAIM_2, OPEN, None, -0.01, "its parts"),
        Decision("claim 2: s_conv, minibatch 10 vs 50 (at capacity 500, per seed)", "10 more stable", 30, 0.02, "A"),
    ]
    out = sequential_columns(table, decisions)
    assert list(out["verdict"])[2] == decisions[2].key  # a decision without a fixed-sample row gets its own
    assert list(out["sequential"]) == ["supported", OPEN, "10 more stable"]
    assert list(out["decided_at_seeds"].astype(object).where(out["decided_at_seeds"].notna(), None)) == [20, None, 30]
    text = "\n".join(sequential_section(decisions, Plan(batch=10, cap=40), 40))
    assert f"| {CLAIM_1} | supported | 20 | 0.1000 | its parts |" in text
    assert f"| {CLAIM_2} | open at the cap (40 seeds) | – |" in text
    assert "the cap of 40 seeds was reached" in text
    assert "open at 30 seeds" in "\n".join(sequential_section(decisions, Plan(batch=10, cap=40), 30))
