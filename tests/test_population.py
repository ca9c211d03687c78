"""The population engine: gradients, equivalence with single runs, independence, determinism, learning."""

import numpy as np
import pytest
import torch

from src.population import (
    AgentSpec,
    SharedSpec,
    exploration_schedule,
    glorot_init,
    layer_shapes,
    mse_gradient,
    q_values,
    sample_slots,
    split_agents,
    train_in_processes,
    train_population,
    unflatten,
)

SHORT = SharedSpec(episodes=8)


def test_gradient_matches_autograd():
    torch.manual_seed(0)
    shapes = layer_shapes(4, (16, 16), 2)
    flat = glorot_init(np.arange(3, dtype=np.uint64), shapes).double()
    flat[:, -2:] = torch.randn(3, 2, dtype=torch.float64)  # non-zero output bias
    x = torch.randn(3, 7, 4, dtype=torch.float64)
    actions = torch.randint(0, 2, (3, 7, 1))
    taken = torch.zeros(3, 7, 2, dtype=torch.float64).scatter_(2, actions, 1.0)
    targets = torch.randn(3, 7, 1, dtype=torch.float64)
    weights = torch.rand(3, 7, 1, dtype=torch.float64)
    grad, loss = mse_gradient(unflatten(flat, shapes), x, taken, targets, weights)

    leaf = flat.clone().requires_grad_(True)
    q = q_values(unflatten(leaf, shapes), x).gather(2, actions)
    expected_loss = (weights * (q - targets) ** 2).sum((1, 2))
    expected_loss.sum().backward()
    torch.testing.assert_close(grad, leaf.grad)
    torch.testing.assert_close(loss, expected_loss.detach())


def test_glorot_uniform_limits_and_zero_biases():
    shapes = layer_shapes(4, (16, 16), 2)
    layers = unflatten(glorot_init(np.arange(50, dtype=np.uint64), shapes), shapes)
    for (w, b), (fan_in, fan_out) in zip(layers, shapes, strict=True):
        limit = np.sqrt(6 / (fan_in + fan_out))
        assert w.abs().max() <= limit and w.abs().max() > 0.9 * limit
        assert float(w.mean()) == pytest.approx(0, abs=0.05 * limit)
        assert torch.all(b == 0)


def test_schedules():
    exponential = exploration_schedule(AgentSpec(), 50)
    assert exponential[0] == 10.0 and exponential[-1] == pytest.approx(0.1)
    assert np.allclose(np.diff(np.log(exponential)), np.log(0.01) / 49)
    linear = exploration_schedule(AgentSpec(explore_schedule="linear"), 5)
    np.testing.assert_allclose(linear, [10.0, 7.525, 5.05, 2.575, 0.1])


def test_sampling():
    seeds = np.arange(4, dtype=np.uint64)
    capacity = np.array([5, 50, 100, 150])
    with_replacement = sample_slots(seeds, 3, capacity, 150, True)
    assert with_replacement.shape == (4, 150) and np.all(with_replacement < capacity[:, None])
    assert len(set(with_replacement[0])) == 5  # 150 draws from 5 slots cover them all
    without = sample_slots(seeds, 3, capacity, 5, False)
    assert all(len(set(row)) == 5 for row in without) and np.all(without < capacity[:, None])
    full = sample_slots(seeds[3:], 3, capacity[3:], 150, False)
    assert sorted(full[0]) == list(range(150))
    # row i depends on its own seed only, not on the other rows
    np.testing.assert_array_equal(sample_slots(seeds[1:2], 3, capacity[1:2], 150, True)[0], with_replacement[1])


MIXED = [
    AgentSpec(seed=0, batch_size=10, capacity=500),
    AgentSpec(seed=1, batch_size=150, capacity=50),
    AgentSpec(seed=2, batch_size=50, capacity=300, lr=0.003, gamma=0.95),
    AgentSpec(seed=3, batch_size=100, capacity=200, fit_batch_size=None, target_sync_episodes=3),
    AgentSpec(seed=0, batch_size=150, capacity=500, explore_schedule="linear", truncation_as_terminal=True),
]


@pytest.fixture(scope="module")
def mixed_population():
    return train_population(SHORT, MIXED)


def test_member_equals_the_agent_trained_alone(mixed_population):
    """Exact to the bit here: every per-agent op is the same, so float results are the same too."""
    for spec, member in zip(MIXED, mixed_population, strict=True):
        (alone,) = train_population(SHORT, [spec])
        np.testing.assert_array_equal(member.episode_return, alone.episode_return)
        np.testing.assert_allclose(member.loss, alone.loss, rtol=1e-5)
        assert member.env_steps == alone.env_steps


def test_same_configs_same_curves(mixed_population):
    again = train_population(SHORT, MIXED)
    for a, b in zip(mixed_population, again, strict=True):
        for name in ("episode_return", "loss", "mean_max_q", "grad_steps"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_changing_one_member_leaves_the_others(mixed_population):
    changed = list(MIXED)
    changed[2] = AgentSpec(seed=9, batch_size=150, capacity=950, lr=0.01, fit_batch_size=7)
    results = train_population(SHORT, changed)
    for i in (0, 1, 3, 4):
        np.testing.assert_array_equal(results[i].episode_return, mixed_population[i].episode_return)
    assert not np.array_equal(results[2].episode_return, mixed_population[2].episode_return)


def test_processes_give_the_same_results(mixed_population):
    split = train_in_processes(SHORT, MIXED, workers=2)
    for a, b in zip(mixed_population, split, strict=True):
        np.testing.assert_array_equal(a.episode_return, b.episode_return)


def test_fit_steps_and_grad_steps(mixed_population):
    # Keras' fit: ceil(batch / 32) Adam steps per env step; null fit_batch_size: one
    for spec, result in zip(MIXED, mixed_population, strict=True):
        np.testing.assert_array_equal(result.grad_steps, result.episode_length * spec.fit_steps)
    assert [s.fit_steps for s in MIXED] == [1, 5, 2, 1, 5]


def test_other_discrete_env_runs():
    (result,) = train_population(SharedSpec(env_id="Acrobot-v1", episodes=2), [AgentSpec(capacity=20)])
    assert np.all(result.episode_return >= -500) and np.all(result.episode_length > 0)


@pytest.mark.slow
def test_a_config_that_learns_beats_random_play():
    """Random play scores about 20 on CartPole; more episodes with bigger batches learn."""
    shared = SharedSpec(episodes=150)
    agents = [AgentSpec(seed=s, batch_size=64, capacity=2000, fit_batch_size=None) for s in range(4)]
    results = train_population(shared, agents)
    last = np.array([r.episode_return[-20:].mean() for r in results])
    assert last.mean() > 100, last  # measured: 149 to 188 for these four seeds


def test_split_keeps_groups_together_and_balances():
    agents = [AgentSpec(seed=s, batch_size=b) for s in range(4) for b in (10, 150)]
    parts = split_agents(agents, 2)
    assert sorted(i for p in parts for i in p) == list(range(8)) and [len(p) for p in parts] == [4, 4]
    assert split_agents(agents, 2, groups=[None] * 8) == parts
    grouped = split_agents(agents, 2, groups=["a", "a", "a", "b", "b", "b", "c", "c"])
    assert sorted(map(sorted, grouped)) == [[0, 1, 2, 6, 7], [3, 4, 5]]
