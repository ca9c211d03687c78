"""Conformance of the two engines: the numpy RNG port, one fit step, acting, initial weights, populations."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import ttest_ind

from src.analysis.metrics import convergence_stability
from src.engine import networks, rng
from src.engine.envs import GymnasiumEnvs
from src.engine.loop import train_population
from src.engine.native import (
    NativePopulation,
    glorot_init,
    kernel_random_bits,
    kernel_sample_slots,
    layer_sizes,
    mlp_state_dict,
)
from src.engine.rng import Stream
from src.engine.spec import CURVES, AgentSpec, NetworkSpec, SharedSpec, check_specs
from src.engine.torch_engine import TorchPopulation, first_max

OBS, ACTIONS = 4, 2  # CartPole
COLUMNS = 2 * OBS + 3  # s, s', a, r, terminal: what both engines store
DUELING = NetworkSpec(target="src.engine.networks.Dueling", kwargs=(("hidden_sizes", (16, 16)),))
BIG_SEED = 2**63 + 12345


# ---- 1. the RNG port ----


@settings(max_examples=60, deadline=None)
@given(
    seeds=st.lists(st.integers(0, 2**64 - 1), min_size=1, max_size=6),
    stream=st.integers(0, 255),
    counter=st.integers(0, 2**63 - 1),
    size=st.integers(0, 40),
)
def test_random_bits_match_the_kernels(seeds, stream, counter, size):
    """Per-row counters (counter, counter + 1, ...) and seeds over the full uint64 range."""
    seeds = np.array(seeds, dtype=np.uint64)
    counters = np.array([(counter + k) % 2**63 for k in range(len(seeds))], dtype=np.int64)
    expected = kernel_random_bits(seeds, stream, counters, size)
    np.testing.assert_array_equal(rng.random_bits(seeds, stream, counters, size), expected)
    keys = rng.stream_keys(seeds, stream, counters)[:, None]  # one value at a time, as the torch engine's act
    np.testing.assert_array_equal(rng.bits(keys, np.arange(size)[None, :]).reshape(expected.shape), expected)


def test_random_bits_match_the_kernels_at_the_edges():
    seeds = np.array([0, 1, 2**63 - 1, 2**63, BIG_SEED, 2**64 - 1], dtype=np.uint64)
    for stream in Stream:
        for counters in (0, np.arange(6) * 2**40, np.full(6, 2**63 - 1)):
            got = rng.random_bits(seeds, stream, counters, 33)
            np.testing.assert_array_equal(got, kernel_random_bits(seeds, int(stream), counters, 33))
    assert len(np.unique(got[:, 0])) == len(seeds)  # seeds >= 2**63 are not folded onto smaller ones


def test_cartpole_starts_are_the_same_from_either_generator():
    """The native engine draws the envs' start states in the kernels, the torch engine in numpy."""
    seeds = np.array([0, 7, BIG_SEED], dtype=np.uint64)
    envs = [GymnasiumEnvs("CartPole-v0", seeds, draw_bits=draw) for draw in (rng.random_bits, kernel_random_bits)]
    starts = [env.reset() for env in envs]
    np.testing.assert_array_equal(starts[1], starts[0])
    assert len(np.unique(starts[0][:, 0])) == len(seeds)
    reset_step = np.array([True, False, True])  # the step after an episode's end draws the next start
    steps = [env.step(np.zeros(3, dtype=np.int64), reset_step)[0] for env in envs]
    np.testing.assert_array_equal(steps[1], steps[0])
    assert not np.array_equal(steps[0][reset_step], starts[0][reset_step])  # a new draw, not the first again


RANDOM123_ANSWERS = [  # Random123's known-answer vectors for philox4x32-10: counter, key, output
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    (
        (0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344),
        (0xA4093822, 0x299F31D0),
        (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1),
    ),
]


@pytest.mark.parametrize(("counter", "key", "expected"), RANDOM123_ANSWERS)
def test_the_generator_is_philox4x32_10(counter, key, expected):
    assert tuple(int(word) for word in rng.philox4x32(counter, key)) == expected
    # the same block through the seed/stream/counter layout: seed = key, block = (index // 4, counter, stream), and
    # values 4 * block to 4 * block + 3 are its four words
    seed, counter_64 = key[0] | key[1] << 32, counter[1] | counter[2] << 32
    counters = np.array([counter_64]).astype(np.uint64).astype(np.int64)
    keys = rng.stream_keys([seed], counter[3], counters)
    if 4 * counter[0] < 2**32:  # a value's index is 32 bits
        assert tuple(int(word) for word in rng.bits(keys, 4 * counter[0] + np.arange(4))) == expected
    if counter[0] == 0:  # values 0-3: numpy's stream and the kernels' own generator
        seeds = np.array([seed], dtype=np.uint64)
        assert tuple(int(word) for word in rng.random_bits(seeds, counter[3], counters, 4)[0]) == expected
        assert tuple(int(word) for word in kernel_random_bits(seeds, counter[3], counters, 4)[0]) == expected


def test_no_two_draws_share_a_pair_on_the_paper_grid():
    """Independence on the paper grid's sizes: 10 seeds x 10^4 steps of the sampling stream (minibatch 150) and
    of the exploration stream, 10^3 env resets and the init of the paper's network. A stream that is a window
    onto another (the former 32-bit keys: 26,580 repeated pairs in the sampling stream alone) repeats runs of
    draws; independent 32-bit draws share a pair of consecutive values with probability about 1e-5 here."""
    seeds, steps = np.repeat(np.arange(10, dtype=np.uint64), 10_000), np.tile(np.arange(10_000), 10)
    streams = [
        (Stream.SAMPLE, seeds, steps, 150),
        (Stream.EXPLORE, seeds, steps, 2),
        (Stream.RESET, seeds[::10], steps[::10], 4),
        (Stream.INIT, np.repeat(np.arange(10, dtype=np.uint64), 3), np.tile(np.arange(3), 10), 16 * 16),
    ]
    pairs = np.concatenate(
        [
            (draws[:, :-1].astype(np.uint64) << np.uint64(32) | draws[:, 1:]).ravel()
            for draws in (kernel_random_bits(s, int(stream), c, size) for stream, s, c, size in streams)
        ]
    )
    pairs.sort()
    assert not (pairs[1:] == pairs[:-1]).any()
    # seeds that differ only above bit 56 (the former keys folded the stream onto them) stay apart
    high = np.array([5 | k << 56 for k in range(8)], dtype=np.uint64)
    firsts = np.concatenate([kernel_random_bits(high, int(stream), 0, 4) for stream in Stream])
    assert len(np.unique(firsts, axis=0)) == len(firsts)


@settings(max_examples=60, deadline=None)
@given(
    agents=st.lists(
        st.tuples(st.integers(0, 2**64 - 1), st.integers(1, 300), st.integers(0, 300)), min_size=1, max_size=5
    ),
    step=st.integers(0, 2**62),
    with_replacement=st.booleans(),
)
def test_sample_slots_match_the_kernels(agents, step, with_replacement):
    """Vectorised over agents with their own capacity and batch; the padding of shorter rows is 0."""
    seeds = np.array([a[0] for a in agents], dtype=np.uint64)
    capacity = np.array([a[1] for a in agents])
    batch = np.array([a[2] if with_replacement else min(a[1], a[2]) for a in agents])
    slots = rng.sample_slots(seeds, step, capacity, batch, with_replacement)
    assert slots.shape == (len(agents), batch.max())
    for i in range(len(agents)):
        expected = kernel_sample_slots(int(seeds[i]), step, int(capacity[i]), int(batch[i]), with_replacement)
        np.testing.assert_array_equal(slots[i, : batch[i]], expected)
        assert np.all(slots[i, batch[i] :] == 0)


# ---- twin populations: the same state in both engines ----


def to_torch_layout(pop: TorchPopulation, sizes: np.ndarray, rows: np.ndarray) -> torch.Tensor:
    """Rows in the kernels' flat layout (W[in, out], b per layer) as rows of the torch engine's layout."""
    out = []
    for row in rows:
        state = mlp_state_dict(sizes, row)
        out.append(np.concatenate([state[name].reshape(-1) for name, _ in pop.layout]))
    return torch.from_numpy(np.stack(out).astype(np.float32))


def twins(
    agents: list[AgentSpec], shared: SharedSpec | None = None, seed: int = 0
) -> tuple[NativePopulation, TorchPopulation]:
    """A native and a torch population in the same random mid-training state: online and target networks that
    differ (biases too), Adam moments, full memories, this step's inputs; every agent learning."""
    shared = shared or SharedSpec()
    native = NativePopulation(replace(shared, engine="native"), agents, OBS, ACTIONS)
    torched = TorchPopulation(replace(shared, engine="torch"), agents, OBS, ACTIONS)
    g = np.random.default_rng(seed)
    n, size = native.params.shape
    online = (native.params + g.normal(scale=0.1, size=(n, size))).astype(np.float32)
    target = g.normal(scale=0.5, size=(n, size)).astype(np.float32)  # another network: often another argmax
    m = g.normal(scale=0.01, size=(n, size)).astype(np.float32)
    v = g.uniform(1e-3, 1e-2, size=(n, size)).astype(np.float32)
    memory = np.zeros_like(native.memory[..., :COLUMNS])
    for i, a in enumerate(agents):
        c = a.capacity
        memory[i, :c, : 2 * OBS] = g.normal(size=(c, 2 * OBS))
        memory[i, :c, 2 * OBS] = g.integers(0, ACTIONS, c)
        memory[i, :c, 2 * OBS + 1] = g.normal(scale=2.0, size=c)  # errors both above and below Huber's 1
        memory[i, :c, 2 * OBS + 2] = g.random(c) < 0.2
    state = {
        "write": g.integers(0, native.capacity),
        "stored": native.capacity,
        "learning": True,
        "episode": g.integers(0, shared.episodes, n),
        "adam_t": g.integers(1, 6, n),
        "obs": g.normal(size=(n, OBS)),
        "next_obs": g.normal(size=(n, OBS)),
        "reward": g.normal(size=n),
        "terminated": g.random(n) < 0.3,
        "truncated": g.random(n) < 0.3,
        "actions": g.integers(0, ACTIONS, n),
        "max_q": g.normal(size=n),
    }
    for pop in (native, torched):
        pop.memory[..., :COLUMNS] = memory
        for name, value in state.items():
            getattr(pop, name)[:] = value
    native.params[:] = target
    native.sync_targets(np.arange(n))  # target := these weights, and the Q_target(s', .) cache refreshed
    native.params[:] = online
    native.adam_m[:], native.adam_v[:] = m, v
    torched.params[:] = to_torch_layout(torched, native.sizes, target)
    torched.sync_targets(np.arange(n))  # the same for the torch engine's cache
    torched.params[:] = to_torch_layout(torched, native.sizes, online)
    torched.adam_m[:] = to_torch_layout(torched, native.sizes, m)
    torched.adam_v[:] = to_torch_layout(torched, native.sizes, v)
    return native, torched


def assert_same_state(native: NativePopulation, torched: TorchPopulation) -> None:
    """Weights to 1e-5, Adam moments and episode losses to 1e-4, the rest exactly."""
    for i in range(len(native.seeds)):
        expected = native.weights(i)
        got = torched.weights(i)
        assert got.keys() == expected.keys()
        for name in expected:
            np.testing.assert_allclose(got[name], expected[name], rtol=1e-5, atol=1e-5, err_msg=f"agent {i} {name}")
    np.testing.assert_array_equal(torched.adam_t, native.adam_t)
    np.testing.assert_allclose(torched.ep_loss, native.ep_loss, rtol=1e-4, atol=1e-7)
    for name in ("ep_return", "ep_length", "ep_max_q", "ep_grad_steps", "write", "stored"):
        np.testing.assert_array_equal(getattr(torched, name), getattr(native, name), err_msg=name)
    np.testing.assert_array_equal(torched.memory[..., :COLUMNS], native.memory[..., :COLUMNS])
    for name in ("adam_m", "adam_v"):
        expected = to_torch_layout(torched, native.sizes, getattr(native, name)).numpy()
        np.testing.assert_allclose(getattr(torched, name).numpy(), expected, rtol=1e-4, atol=1e-7, err_msg=name)


# ---- 2. one fit step, and acting ----


@pytest.mark.parametrize("with_replacement", [True, False], ids=["replace", "no-replace"])
@pytest.mark.parametrize(
    "batch_size, fit_batch_size, fit_targets",
    [
        (10, 32, "minibatch"),
        (150, 32, "minibatch"),
        (150, None, "minibatch"),
        (10, None, "minibatch"),
        (150, 32, "chunk"),
        (20, 1, "chunk"),
    ],  # fmt: skip
)
@pytest.mark.parametrize("loss", ["mse", "huber"])
@pytest.mark.parametrize("double", [True, False], ids=["double", "dqn"])
def test_one_fit_step_matches_the_kernels(double, loss, batch_size, fit_batch_size, fit_targets, with_replacement):
    """150 = 5 Keras fit chunks of 32; fit_batch_size None: one Adam step on the whole minibatch; chunk targets:
    predicted again before each chunk (with fit_batch_size 1, Keras' fit once per sample)."""
    agent = AgentSpec(seed=7, capacity=500, batch_size=batch_size, fit_batch_size=fit_batch_size)
    agent = replace(agent, double=double, loss=loss, fit_targets=fit_targets)
    native, torched = twins([agent], SharedSpec(sample_with_replacement=with_replacement))
    assert_same_state(native, torched)
    before, target = native.weights(0), mlp_state_dict(native.sizes, native.target[0])
    step = 123_456
    native.remember_and_learn(step)
    torched.remember_and_learn(step)
    assert disagreements(before, target, native, agent, step) > 0  # so double=True and False differ here
    assert native.ep_grad_steps[0] == agent.fit_steps
    assert not np.allclose(native.weights(0)["0.weight"], before["0.weight"], atol=1e-4)  # it did learn
    assert_same_state(native, torched)


def mlp64(state: dict[str, torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """networks.MLP in float64 on a state_dict."""
    layers = len(state) // 2
    for k in range(layers):
        x = x @ state[f"{2 * k}.weight"].T + state[f"{2 * k}.bias"]
        x = x.relu() if k < layers - 1 else x
    return x


def disagreements(online: dict, target: dict, pop: NativePopulation, agent: AgentSpec, step: int) -> int:
    """How many of agent 0's minibatch samples at ``step`` have argmax_a Q_online(s', a) != argmax_a Q_target(s', a),
    i.e. where Double DQN's target differs from DQN's (call it after the step, with the weights before it)."""
    slots = rng.sample_slots([agent.seed], step, agent.capacity, agent.batch_size, pop.shared.sample_with_replacement)
    batch = pop.memory[0, slots[0]].astype(np.float64)
    s2 = torch.from_numpy(batch[:, OBS : 2 * OBS])
    o64, t64 = ({k: torch.tensor(v, dtype=torch.float64) for k, v in d.items()} for d in (online, target))
    differ = (mlp64(o64, s2).argmax(1) != mlp64(t64, s2).argmax(1)).numpy()
    return int((differ & (batch[:, 2 * OBS + 2] == 0)).sum())  # a terminal sample's target has no Q_target


def keras_fit_step(agent: AgentSpec, pop: NativePopulation, step: int) -> tuple[dict[str, np.ndarray], float]:
    """The reference, written from the paper and Keras in float64: store the transition, sample, compute eq. 3's
    targets (or DQN's) with the weights before the step, then one epoch of Keras' fit: per chunk, the loss
    averaged over all outputs (targets = predictions except at the taken action) and one Keras Adam step.
    Returns agent 0's new weights and the summed chunk losses; checks that both of Huber's branches occur."""
    as64 = lambda d: {k: torch.tensor(v, dtype=torch.float64) for k, v in d.items()}  # noqa: E731
    online, target = as64(pop.weights(0)), as64(mlp_state_dict(pop.sizes, pop.target[0]))
    m, v = as64(mlp_state_dict(pop.sizes, pop.adam_m[0])), as64(mlp_state_dict(pop.sizes, pop.adam_v[0]))
    memory = pop.memory[0, : agent.capacity, :COLUMNS].astype(np.float64)
    terminal = pop.terminated[0] or (pop.truncated[0] and agent.truncation_as_terminal)
    memory[pop.write[0]] = [*pop.obs[0], *pop.next_obs[0], pop.actions[0], pop.reward[0], terminal]
    slots = rng.sample_slots([agent.seed], step, agent.capacity, agent.batch_size, pop.shared.sample_with_replacement)
    batch = torch.from_numpy(memory[slots[0]])
    s, s2, a = batch[:, :OBS], batch[:, OBS : 2 * OBS], batch[:, 2 * OBS].long()
    r, done = batch[:, 2 * OBS + 1], batch[:, 2 * OBS + 2]

    def targets(weights: dict) -> torch.Tensor:
        q_target = mlp64(target, s2)
        pick = (mlp64(weights, s2) if agent.double else q_target).argmax(1)
        return r + agent.gamma * (1 - done) * q_target[torch.arange(len(a)), pick]

    y = targets(online)
    params = {k: p.clone().requires_grad_() for k, p in online.items()}
    (b1, b2), eps, t = pop.shared.adam_betas, pop.shared.adam_eps, int(pop.adam_t[0])
    width, total, branches = agent.fit_batch_size or agent.batch_size, 0.0, set()
    for lo in range(0, agent.batch_size, width):
        if agent.fit_targets == "chunk":  # predict, fit one chunk, predict again
            with torch.no_grad():
                y = targets(params)
        q = mlp64(params, s[lo : lo + width])
        labels = q.detach().clone()
        labels[torch.arange(len(q)), a[lo : lo + width]] = y[lo : lo + width]
        error = (q - labels).abs()
        if agent.loss == "huber":
            branches |= {"linear"} if (error > 1).any() else set()
            branches |= {"quadratic"} if ((error < 1) & (error > 0)).any() else set()
            loss = torch.where(error <= 1, 0.5 * error**2, error - 0.5).mean()
        else:
            loss = (error**2).mean()
        grads = torch.autograd.grad(loss, list(params.values()))
        t += 1
        rate = agent.lr * (1 - b2**t) ** 0.5 / (1 - b1**t)
        with torch.no_grad():
            for (k, p), g in zip(params.items(), grads, strict=True):
                m[k] = b1 * m[k] + (1 - b1) * g
                v[k] = b2 * v[k] + (1 - b2) * g * g
                p -= rate * m[k] / (v[k].sqrt() + eps)
        total += loss.item()
    assert agent.loss != "huber" or branches == {"linear", "quadratic"}  # both of Huber's branches occur
    return {k: p.detach().numpy() for k, p in params.items()}, total


@pytest.mark.parametrize("engine", ["native", "torch"])
@pytest.mark.parametrize(
    "batch_size, fit_batch_size, fit_targets",
    [(150, 32, "minibatch"), (150, None, "minibatch"), (10, 32, "minibatch"), (150, 32, "chunk"), (40, 1, "chunk")],
)
@pytest.mark.parametrize("loss", ["mse", "huber"])
@pytest.mark.parametrize("double", [True, False], ids=["double", "dqn"])
def test_one_fit_step_matches_a_float64_keras_reference(double, loss, batch_size, fit_batch_size, fit_targets, engine):
    """Guards against a mistake both engines share: the step as the paper and Keras define it (and as Keras
    scripts that call fit once per sample define it: fit_targets=chunk)."""
    agent = AgentSpec(seed=11, capacity=300, batch_size=batch_size, fit_batch_size=fit_batch_size)
    agent = replace(agent, double=double, loss=loss, gamma=0.95, lr=0.01, truncation_as_terminal=True)
    agent = replace(agent, fit_targets=fit_targets)
    native, torched = twins([agent], seed=4)
    online, target = native.weights(0), mlp_state_dict(native.sizes, native.target[0])
    expected, expected_loss = keras_fit_step(agent, native, step=77)
    pop = native if engine == "native" else torched
    pop.remember_and_learn(77)
    assert disagreements(online, target, native, agent, 77) > 0  # so double=True and False differ here
    for name, value in expected.items():
        np.testing.assert_allclose(pop.weights(0)[name], value, rtol=1e-4, atol=2e-6, err_msg=name)
    np.testing.assert_allclose(pop.ep_loss[0], expected_loss, rtol=1e-5)


FIT_MIX = [
    AgentSpec(seed=0, capacity=500, batch_size=10),
    AgentSpec(seed=1, capacity=150, batch_size=150),
    AgentSpec(seed=2, capacity=300, batch_size=150, fit_batch_size=None, double=False, loss="huber", lr=0.003),
    AgentSpec(seed=BIG_SEED, capacity=200, batch_size=100, fit_batch_size=7, loss="huber", gamma=0.95),
    AgentSpec(seed=4, capacity=64, batch_size=33, double=False, truncation_as_terminal=True),
    AgentSpec(seed=5, capacity=100, batch_size=20, truncation_as_terminal=True),  # not learning yet
    AgentSpec(seed=6, capacity=100, batch_size=20),  # a reset step: nothing stored, nothing learnt
    AgentSpec(seed=7, capacity=100, batch_size=20),  # finished: not running
]


@pytest.mark.parametrize("with_replacement", [True, False], ids=["replace", "no-replace"])
def test_one_fit_step_of_a_mixed_population_matches_the_kernels(with_replacement):
    native, torched = twins(FIT_MIX, SharedSpec(sample_with_replacement=with_replacement), seed=1)
    for pop in (native, torched):
        pop.learning[5] = False
        pop.reset_step[6] = True
        pop.truncated[[4, 5]] = True
        pop.keep_running(pop.running_now != 7)
    before = [native.weights(i) for i in range(len(FIT_MIX))]
    memory_before = native.memory.copy()
    for step in (10, 11):  # two steps: the second one starts from the first one's Adam state
        native.remember_and_learn(step)
        torched.remember_and_learn(step)
        assert_same_state(native, torched)
    assert native.memory[4, (native.write[4] - 1) % 64, 2 * OBS + 2] == 1  # truncation as terminal
    np.testing.assert_array_equal(native.ep_grad_steps, [2, 10, 2, 30, 4, 0, 0, 0])
    for i in (5, 6, 7):
        for name, value in before[i].items():
            np.testing.assert_array_equal(torched.weights(i)[name], value)
    np.testing.assert_array_equal(torched.memory[6:, :, :COLUMNS], memory_before[6:, :, :COLUMNS])


@pytest.mark.parametrize("exploration", ["boltzmann", "epsilon_greedy"])
def test_act_matches_the_kernels(exploration):
    """Many agents, several steps, temperatures (or epsilons) from 10 to 0.1."""
    agents = [AgentSpec(seed=s, capacity=20, batch_size=5) for s in [*range(30), BIG_SEED]]
    shared = SharedSpec(exploration=exploration, episodes=50)
    native, torched = twins(agents, shared, seed=2)
    g = np.random.default_rng(3)
    greedy_differs = 0
    for step in range(20):
        obs = g.normal(scale=2.0, size=(len(agents), OBS)).astype(np.float32)
        native.obs[:], torched.obs[:] = obs, obs
        native.act(step)
        torched.act(step)
        np.testing.assert_array_equal(torched.actions, native.actions)
        np.testing.assert_allclose(torched.max_q, native.max_q, rtol=1e-5, atol=1e-6)
        q = torched.q_values(torched.params, torch.from_numpy(obs)[:, None, :])[:, 0].detach().numpy()
        greedy_differs += int((native.actions != q.argmax(axis=1)).sum())
    assert 0 < greedy_differs < 20 * len(agents)  # it explores, and not uniformly at random


# ---- 3. the torch engine: a member equals the agent alone; determinism ----

SHORT_TORCH = SharedSpec(episodes=6, engine="torch")
TORCH_MIXED = [
    AgentSpec(seed=0, batch_size=10, capacity=200),
    AgentSpec(seed=1, batch_size=150, capacity=50),
    AgentSpec(seed=2, batch_size=50, capacity=150, lr=0.003, gamma=0.95, double=False),
    AgentSpec(seed=3, batch_size=100, capacity=100, fit_batch_size=None, target_sync_episodes=3, loss="huber"),
    AgentSpec(seed=BIG_SEED, batch_size=150, capacity=200, explore_schedule="linear", truncation_as_terminal=True),
]


def assert_identical(a, b) -> None:
    for name in CURVES:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.env_steps == b.env_steps
    assert a.weights.keys() == b.weights.keys()
    for name in a.weights:
        np.testing.assert_array_equal(a.weights[name], b.weights[name], err_msg=name)


@pytest.fixture(scope="module")
def torch_mixed():
    return train_population(SHORT_TORCH, TORCH_MIXED)


def test_torch_member_equals_the_agent_trained_alone(torch_mixed):
    """Bitwise on CPU: every per-agent product has the same shape whatever the population."""
    for spec, member in zip(TORCH_MIXED, torch_mixed, strict=True):
        (alone,) = train_population(SHORT_TORCH, [spec])
        assert_identical(member, alone)
        assert np.all(np.isfinite(member.loss)) and member.grad_steps.sum() > 0


def test_torch_is_deterministic(torch_mixed):
    for a, b in zip(torch_mixed, train_population(SHORT_TORCH, TORCH_MIXED), strict=True):
        assert_identical(a, b)
    assert len({r.episode_return.tobytes() for r in torch_mixed}) == len(TORCH_MIXED)  # the members do differ


PER_AGENT = ("write", "stored", "learning", "episode", "adam_t", "obs", "next_obs", "reward", "terminated", "truncated")
PER_AGENT += ("reset_step", "actions", "max_q", "ep_return", "ep_length", "ep_max_q", "ep_loss", "ep_grad_steps")


def alone(pop: TorchPopulation, agents: list[AgentSpec], i: int) -> TorchPopulation:
    """A population of agent i alone, in its state in ``pop``."""
    one = TorchPopulation(pop.shared, [agents[i]], OBS, ACTIONS)
    for name in ("params", "target", "adam_m", "adam_v"):
        getattr(one, name)[:] = getattr(pop, name)[i]
    one.memory[0] = pop.memory[i, : agents[i].capacity]
    for name in PER_AGENT:
        getattr(one, name)[0] = getattr(pop, name)[i]
    return one


def assert_same_member(pop: TorchPopulation, one: TorchPopulation, i: int) -> None:
    for name in ("params", "target", "adam_m", "adam_v"):
        assert torch.equal(getattr(pop, name)[i], getattr(one, name)[0]), name
    np.testing.assert_array_equal(pop.memory[i, : len(one.memory[0])], one.memory[0])
    for name in PER_AGENT:
        np.testing.assert_array_equal(getattr(pop, name)[i], getattr(one, name)[0], err_msg=name)


STEP_MIX = [  # minibatch sizes interleaved, so that the engine's order by minibatch size is not theirs
    AgentSpec(seed=0, capacity=200, batch_size=10),
    AgentSpec(seed=1, capacity=150, batch_size=150, loss="huber"),
    AgentSpec(seed=2, capacity=300, batch_size=50, double=False),
    AgentSpec(seed=3, capacity=100, batch_size=100, fit_targets="chunk", truncation_as_terminal=True),
    AgentSpec(seed=4, capacity=64, batch_size=33, fit_batch_size=7, fit_targets="chunk", loss="huber"),
    AgentSpec(seed=5, capacity=100, batch_size=150, fit_batch_size=None, double=False),
    AgentSpec(seed=6, capacity=120, batch_size=20),  # not learning yet
    AgentSpec(seed=7, capacity=120, batch_size=64),  # a reset step: nothing stored, nothing learnt
    AgentSpec(seed=BIG_SEED, capacity=250, batch_size=150),
]


@pytest.mark.parametrize("running", ["all", "some"])
def test_one_torch_step_of_a_population_equals_each_agent_alone(running):
    """Bitwise, state and all: the population's gathers, its order by minibatch size and its fitting of chunk k on
    a prefix of the agents against each agent stepped alone."""
    _, pop = twins(STEP_MIX, seed=5)
    pop.learning[6], pop.reset_step[7] = False, True
    if running == "some":
        pop.keep_running(np.isin(pop.running_now, [0, 2, 3, 5, 8]))
    members = [alone(pop, STEP_MIX, i) for i in pop.running_now]
    for step in (30, 31):
        pop.act(step)
        pop.remember_and_learn(step)
        for i, one in zip(pop.running_now, members, strict=True):
            one.act(step)
            one.remember_and_learn(step)
            assert_same_member(pop, one, i)
    assert pop.ep_grad_steps[[0, 2, 3, 5, 8]].min() > 0 and pop.ep_grad_steps[[6, 7]].max() == 0


def test_first_max_is_torch_argmax():
    """The first maximum, a NaN above any number, as torch.argmax picks it."""
    g = torch.Generator().manual_seed(0)
    for actions in (2, 3, 5):
        q = torch.randint(0, 4, (500, 9, actions), generator=g).float()
        q[q == 3] = float("nan")  # ties, NaNs, and rows of NaNs
        assert torch.equal(first_max(q), q.argmax(dim=-1))


class GenericMLP(networks.MLP):
    """networks.MLP by another name: the torch engine evaluates it as any module (vmap over functional_call)."""


def test_a_generic_module_gives_the_mlp_numbers():
    """The torch engine's MLP shortcut (batched matrix products, its backward by hand) and its path for any module
    (vmap, autograd) agree: the forward bitwise, training up to float32 rounding, as the backward's summation order
    is the CPU's BLAS choice (bitwise on one CI CPU, 1.4e-7 relative on an AVX2-only EPYC)."""
    agents = TORCH_MIXED[:2] + TORCH_MIXED[3:4]
    shared = replace(SHORT_TORCH, episodes=4)
    generic = replace(shared, network=NetworkSpec(target=f"{__name__}.GenericMLP", kwargs=shared.network.kwargs))
    mlp, module = (TorchPopulation(s, agents, OBS, ACTIONS) for s in (shared, generic))
    x = torch.from_numpy(np.random.default_rng(0).normal(size=(len(agents), 33, OBS)).astype(np.float32))
    assert torch.equal(mlp.q_values(mlp.params, x), module.q_values(module.params, x))
    for a, b in zip(train_population(shared, agents), train_population(generic, agents), strict=True):
        for name in ("episode_return", "episode_length", "exploration", "grad_steps"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        for name in ("loss", "mean_max_q"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-6, err_msg=name)
        assert a.env_steps == b.env_steps
        for name in a.weights:
            np.testing.assert_allclose(a.weights[name], b.weights[name], rtol=1e-5, atol=1e-6, err_msg=name)


@pytest.mark.parametrize(
    "network", [DUELING, NetworkSpec(kwargs=(("hidden_sizes", (16, 1)),))], ids=["dueling", "mlp-16-1"]
)
def test_torch_member_equals_the_agent_alone_with_one_unit_layers(network):
    shared = SharedSpec(episodes=3, engine="torch", network=network)
    agents = [AgentSpec(seed=0, capacity=50, batch_size=10), AgentSpec(seed=1, capacity=60, batch_size=40)]
    for member, spec in zip(train_population(shared, agents), agents, strict=True):
        assert_identical(member, train_population(shared, [spec])[0])


def test_the_engines_give_the_same_short_runs():
    """Until float differences flip an action the curves are the same (measured: these agents agree on every
    return over 20 episodes, so 5 leave a margin)."""
    shared = SharedSpec(episodes=5)
    agents = TORCH_MIXED[:1] + TORCH_MIXED[2:4]
    native = train_population(shared, agents)
    torched = train_population(replace(shared, engine="torch"), agents)
    for a, b in zip(native, torched, strict=True):
        np.testing.assert_array_equal(b.episode_return, a.episode_return)
        np.testing.assert_array_equal(b.grad_steps, a.grad_steps)
        np.testing.assert_allclose(b.loss, a.loss, rtol=1e-4)  # measured: 2e-7
        np.testing.assert_allclose(b.mean_max_q, a.mean_max_q, rtol=1e-5)  # measured: 8e-8
        for name in a.weights:
            np.testing.assert_allclose(b.weights[name], a.weights[name], rtol=1e-4, atol=1e-5)  # measured: 1.2e-7


# ---- 4. the same initial weights; the native weights in networks.MLP ----


@pytest.mark.parametrize("hidden", [(16, 16), (8, 5, 3), (7,)])
def test_both_engines_start_from_the_same_weights(hidden):
    seeds = np.array([0, 1, 99, BIG_SEED], dtype=np.uint64)
    sizes = layer_sizes(OBS, hidden, ACTIONS)
    flat = glorot_init(seeds, sizes)
    initial = networks.keras_init(networks.MLP(OBS, ACTIONS, hidden), seeds)
    for i in range(len(seeds)):
        expected = mlp_state_dict(sizes, flat[i])
        assert list(expected) == list(initial)
        for name, value in expected.items():
            np.testing.assert_array_equal(initial[name][i], value, err_msg=name)
    shared = SharedSpec(network=NetworkSpec(kwargs=(("hidden_sizes", hidden),)))
    agents = [AgentSpec(seed=int(s)) for s in seeds]
    native = NativePopulation(shared, agents, OBS, ACTIONS)
    torched = TorchPopulation(replace(shared, engine="torch"), agents, OBS, ACTIONS)
    for i in range(len(seeds)):
        for name, value in native.weights(i).items():
            np.testing.assert_array_equal(torched.weights(i)[name], value, err_msg=name)
    assert not np.array_equal(initial["0.weight"][0], initial["0.weight"][3])


def test_native_weights_load_into_the_mlp_module():
    """load_state_dict of the kernels' weights gives the Q-values the kernels act on; a greedy agent takes
    their argmax."""
    greedy = dict(explore_schedule="linear", explore_start=0.0, explore_end=0.0)
    agents = [AgentSpec(seed=s, capacity=20, batch_size=5, **greedy) for s in (3, 4, BIG_SEED)]
    native, _ = twins(agents, SharedSpec(exploration="epsilon_greedy"), seed=4)
    native.obs[:] = np.random.default_rng(5).normal(scale=2.0, size=native.obs.shape)
    native.act(0)
    for i in range(len(agents)):
        mlp = networks.MLP(OBS, ACTIONS)
        mlp.load_state_dict({name: torch.from_numpy(value) for name, value in native.weights(i).items()})
        with torch.no_grad():
            q = mlp(torch.from_numpy(native.obs[i])).numpy()
        assert np.abs(native.weights(i)["4.bias"]).max() > 0  # the biases are part of the check
        np.testing.assert_allclose(native.max_q[i], q.max(), rtol=1e-5, atol=1e-6)
        assert native.actions[i] == q.argmax()


# ---- 5. any module in the torch engine; the native engine refuses ----


def test_dueling_trains_in_the_torch_engine_only():
    """Finite curves that learn; the native engine refuses it, naming engine=torch."""
    shared = SharedSpec(episodes=3, engine="torch", network=DUELING)
    agents = [AgentSpec(seed=0, capacity=50, batch_size=10), AgentSpec(seed=1, capacity=60, batch_size=40)]
    results = train_population(shared, agents)
    for r in results:
        for name in CURVES:
            assert np.all(np.isfinite(getattr(r, name))), name
        assert r.grad_steps.sum() > 0 and r.loss.min() > 0
        assert {name.split(".")[0] for name in r.weights} == {"body", "value", "advantage"}
    initial = networks.keras_init(networks.build_network(DUELING, OBS, ACTIONS), np.array([0], dtype=np.uint64))
    assert not np.array_equal(results[0].weights["advantage.weight"], initial["advantage.weight"][0])
    with pytest.raises(ValueError, match="use engine=torch"):
        check_specs(replace(shared, engine="native"), agents)
    with pytest.raises(ValueError, match="use engine=torch"):
        train_population(replace(shared, engine="native"), agents)


# ---- 6. agent.double and agent.loss change training ----


@pytest.mark.parametrize("engine", ["native", "torch"])
def test_double_and_loss_change_training(engine):
    base = AgentSpec(seed=0, capacity=100, batch_size=32, lr=0.01)  # measured: lr 0.001 flips no argmax in 5
    agents = [base, replace(base, double=False), replace(base, loss="huber")]
    default, dqn, huber = train_population(SharedSpec(episodes=5, engine=engine), agents)
    for other in (dqn, huber):
        assert not np.allclose(other.loss, default.loss, rtol=1e-2)
        assert not np.allclose(other.weights["0.weight"], default.weights["0.weight"], atol=1e-3)
    assert np.all(huber.loss < default.loss)  # Huber is at most half the squared error (delta 1)


# ---- 7. (slow) the engines agree over 20 seeds ----


@pytest.mark.slow
def test_engines_agree_statistically_over_20_seeds():
    """The paper's 50 episodes, capacity 500, minibatch 10 and 150: Welch's t-test on convergence stability and
    mean return per seed (measured for the 40 agents: native 1 s, torch 9 s)."""
    agents = [AgentSpec(seed=s, capacity=500, batch_size=b) for b in (10, 150) for s in range(20)]
    results, seconds = {}, {}
    for engine in ("native", "torch"):
        start = time.perf_counter()
        results[engine] = train_population(SharedSpec(episodes=50, engine=engine), agents)
        seconds[engine] = time.perf_counter() - start
    p_values, identical = {}, {}
    for k, batch in enumerate((10, 150)):
        runs = {engine: r[20 * k : 20 * (k + 1)] for engine, r in results.items()}
        pairs = zip(runs["native"], runs["torch"], strict=True)
        identical[batch] = sum(np.array_equal(a.episode_return, b.episode_return) for a, b in pairs)
        metrics = {
            "s_conv": lambda r: convergence_stability(r.episode_return, 0, 200),
            "mean_return": lambda r: r.episode_return.mean(),
        }
        for name, metric in metrics.items():
            a, b = ([metric(r) for r in runs[engine]] for engine in ("native", "torch"))
            p_values[batch, name] = ttest_ind(a, b, equal_var=False).pvalue
    print(f"\nwall times {seconds}; Welch p-values {p_values}; identical curves of 20 {identical}")
    assert all(p > 0.01 for p in p_values.values()), p_values
