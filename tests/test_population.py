"""The population engine: gradients, equivalence with single runs, independence, determinism, learning."""

from dataclasses import replace

import numpy as np
import pytest
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st

from src.engine import rng
from src.engine.loop import train_population
from src.engine.native import glorot_init, layer_sizes, mse_gradient
from src.engine.rng import Stream, random_bits
from src.engine.spec import AgentSpec, NetworkSpec, SharedSpec, exploration_schedule


def sample_slots(seed: int, step: int, capacity: int, batch: int, with_replacement: bool) -> np.ndarray:
    """One agent's minibatch slots at a step."""
    return rng.sample_slots([seed], step, capacity, batch, with_replacement)[0]


SHORT = SharedSpec(episodes=8)


def autograd_loss(sizes, params, x, taken, y, weight) -> torch.Tensor:
    """The reference: the same network and loss in float64 PyTorch."""
    h, offset = torch.as_tensor(x, dtype=torch.float64), 0
    for layer, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        w = params[offset : offset + fan_in * fan_out].view(fan_in, fan_out)
        offset += fan_in * fan_out
        h = h @ w + params[offset : offset + fan_out]
        offset += fan_out
        if layer < len(sizes) - 2:
            h = h.relu()
    q = h[torch.arange(len(taken)), torch.as_tensor(taken)]
    return (torch.as_tensor(weight, dtype=torch.float64) * (q - torch.as_tensor(y, dtype=torch.float64)) ** 2).sum()


@settings(max_examples=25, deadline=None)
@given(
    hidden=st.lists(st.integers(1, 24), min_size=1, max_size=3),
    samples=st.integers(1, 40),
    seed=st.integers(0, 2**32 - 1),
)
@example(hidden=[16, 16], samples=32, seed=1)  # the paper's network: its 16-unit layers summed sample by sample
@example(hidden=[32, 16, 5], samples=23, seed=2)  # two groups of 16 units, then lane sums below 16
@example(hidden=[16, 9], samples=1, seed=3)
def test_gradient_matches_autograd(hidden, samples, seed):
    """Any depth and width, any number of samples (partial vector blocks included); layers of 16 and 32 units take
    the sample-by-sample sums, others the lane sums."""
    rng = np.random.default_rng(seed)
    sizes = layer_sizes(4, hidden, 3)
    params = glorot_init(np.array([seed], dtype=np.uint64), sizes)[0]
    params += rng.normal(scale=0.1, size=params.shape).astype(np.float32)  # non-zero biases too
    x = rng.normal(size=(samples, 4)).astype(np.float32)
    taken, y = rng.integers(0, 3, samples), rng.normal(size=samples).astype(np.float32)
    weight = rng.random(samples).astype(np.float32)
    grad, loss = mse_gradient(sizes, params, x, taken, y, weight)

    leaf = torch.tensor(params, dtype=torch.float64, requires_grad=True)
    expected = autograd_loss(sizes, leaf, x, taken, y, weight)
    expected.backward()
    np.testing.assert_allclose(loss, expected.item(), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(grad, leaf.grad.numpy(), rtol=1e-3, atol=1e-5)


def test_glorot_uniform_limits_and_zero_biases():
    sizes = layer_sizes(4, (16, 16), 2)
    params, offset = glorot_init(np.arange(50, dtype=np.uint64), sizes), 0
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
        w = params[:, offset : offset + fan_in * fan_out]
        b = params[:, offset + fan_in * fan_out : offset + fan_in * fan_out + fan_out]
        offset += fan_in * fan_out + fan_out
        limit = np.sqrt(6 / (fan_in + fan_out))
        assert np.abs(w).max() <= limit and np.abs(w).max() > 0.9 * limit
        assert float(w.mean()) == pytest.approx(0, abs=0.05 * limit)
        assert np.all(b == 0)


def test_random_streams_are_pinned_and_per_seed():
    """The generator's values are part of every result: they must not change unnoticed between versions (they
    changed on purpose when a block's four words became four values: value 0 is the same)."""
    seeds = np.array([0, 1, 2**63 + 5], dtype=np.uint64)
    bits = random_bits(seeds, Stream.SAMPLE, 7, 4)
    assert bits[0].tolist() == [979231632, 3963536022, 1559750547, 3392531079]
    assert bits[2].tolist() == [1716444585, 3848269500, 1308654913, 1269845988]
    assert random_bits(np.array([3], dtype=np.uint64), Stream.RESET, 11, 3)[0].tolist() == [
        841895832,
        2472023102,
        3327980211,
    ]
    np.testing.assert_array_equal(random_bits(seeds[1:2], Stream.SAMPLE, 7, 4)[0], bits[1])


def test_schedules():
    exponential = exploration_schedule(AgentSpec(), 50)
    assert exponential[0] == 10.0 and exponential[-1] == pytest.approx(0.1)
    assert np.allclose(np.diff(np.log(exponential)), np.log(0.01) / 49)
    linear = exploration_schedule(AgentSpec(explore_schedule="linear"), 5)
    np.testing.assert_allclose(linear, [10.0, 7.525, 5.05, 2.575, 0.1])


def test_sampling():
    with_replacement = sample_slots(0, 3, 5, 150, True)
    assert with_replacement.min() >= 0 and with_replacement.max() < 5
    assert len(set(with_replacement)) == 5  # 150 draws from 5 slots cover them all
    without = [sample_slots(seed, 3, capacity, 5, False) for seed in range(4) for capacity in (5, 50, 150)]
    assert all(len(set(slots)) == 5 for slots in without)
    assert sorted(sample_slots(1, 3, 150, 150, False)) == list(range(150))  # the whole memory, once each
    assert not np.array_equal(sample_slots(1, 3, 150, 10, True), sample_slots(1, 4, 150, 10, True))


@settings(max_examples=30, deadline=None)
@given(capacity=st.integers(1, 300), draws=st.integers(1, 300), seed=st.integers(0, 2**63 - 1))
def test_sampling_without_replacement_is_a_uniform_subset(capacity, draws, seed):
    batch = min(capacity, draws)
    slots = sample_slots(seed, 0, capacity, batch, False)
    assert len(set(slots)) == batch and slots.min() >= 0 and slots.max() < capacity


def test_sampling_is_uniform():
    counts = np.bincount(np.concatenate([sample_slots(7, step, 10, 100, True) for step in range(200)]), minlength=10)
    assert counts.min() > 1800 and counts.max() < 2200  # 20,000 draws, 2,000 expected per slot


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


def test_a_stopped_agent_leaves_at_once_and_its_curves_end(mixed_population):
    asked = []

    def stop_early(i: int, returns: np.ndarray) -> bool:
        asked.append((i, len(returns)))
        return i == 1 and len(returns) == 3

    results = train_population(SHORT, MIXED, stop_early=stop_early)
    stopped, schedule = results[1], exploration_schedule(MIXED[1], SHORT.episodes)
    assert (1, 4) not in asked and (0, 7) in asked  # asked at each episode end but the last, until stopped
    for name in ("episode_return", "episode_length", "loss", "exploration", "mean_max_q", "grad_steps"):
        curve, trained = getattr(stopped, name), getattr(mixed_population[1], name)
        assert np.isnan(curve[3:]).all() and not np.isnan(curve[:3]).any()
        np.testing.assert_array_equal(curve[:3], trained[:3])  # the same agent up to its stop
    np.testing.assert_array_equal(stopped.exploration[:3], schedule[:3])
    assert stopped.env_steps < mixed_population[1].env_steps
    for i in (0, 2, 3, 4):  # the others train on as if nothing happened
        np.testing.assert_array_equal(results[i].episode_return, mixed_population[i].episode_return)


def test_fit_steps_and_grad_steps(mixed_population):
    # Keras' fit: ceil(batch / 32) Adam steps per env step; null fit_batch_size: one
    for spec, result in zip(MIXED, mixed_population, strict=True):
        np.testing.assert_array_equal(result.grad_steps, result.episode_length * spec.fit_steps)
    assert [s.fit_steps for s in MIXED] == [1, 5, 2, 1, 5]


@pytest.mark.parametrize(
    "shared, agent, message",
    [
        (
            SharedSpec(sample_with_replacement=False),
            AgentSpec(batch_size=150, capacity=50),
            r"agent 0: batch_size must be <= capacity \(50\) when sample_with_replacement=false, got 150",
        ),
        (SHORT, AgentSpec(capacity=0), "agent 0: capacity must be an integer >= 1, got 0"),
        (SHORT, AgentSpec(fit_batch_size=0), "fit_batch_size must be null or an integer >= 1"),
        (SharedSpec(network=NetworkSpec(kwargs=(("hidden_sizes", (16, 0)),))), AgentSpec(), "hidden_sizes"),
        (SHORT, AgentSpec(explore_end=0.0), "explore_end must be a temperature > 0"),
        (replace(SHORT, episodes=1), AgentSpec(), "episodes must be an integer >= 2"),
    ],
)
def test_specs_the_kernels_cannot_train_are_refused(shared, agent, message):
    with pytest.raises(ValueError, match=message):
        train_population(shared, [agent])
    with pytest.raises(ValueError, match="without replacement"):
        sample_slots(0, 0, 5, 6, False)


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


def test_kernels_restore_the_callers_floating_point_state(mixed_population):
    """The kernels flush denormals to zero while they run, and only then."""
    tiny = np.array([1e-39], dtype=np.float32)  # a float32 denormal
    assert tiny[0] != 0 and (tiny * np.float32(1.0))[0] == tiny[0]
    train_population(SHORT, MIXED[:1])
    assert (tiny * np.float32(1.0))[0] == tiny[0] and (tiny / np.float32(2.0))[0] != 0
