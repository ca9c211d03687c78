"""The torch engine: the native engine's semantics in PyTorch, for any Q-network module, on CPU or GPU.

Each agent's parameters are one row of a flat [agents, P] tensor (the module's parameters in
``named_parameters`` order); ``torch.func.functional_call`` under ``vmap`` evaluates the module for every
agent at once. Every matrix product has a fixed shape per agent (one observation when acting, one chunk
of ``fit_batch_size`` samples when learning, padded with zero-weight samples), so a member's numbers do not
depend on the population (bitwise on CPU, tested). Exploration numbers and minibatch slots come from the
same counter-based streams as the kernels' (``rng.py``).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import numpy as np
import torch
from numpy.typing import NDArray
from torch.func import functional_call, vmap
from torch.nn import functional

from src.engine.networks import MLP, build_network, keras_init
from src.engine.rng import Stream, below, sample_slots, stream_keys, unit_floats
from src.engine.spec import AgentSpec, SharedSpec
from src.engine.state import PopulationState

REFRESH_ROWS = 32  # stored transitions per block when the Q_target cache is refreshed


def resolve_device(device: str) -> str:
    """``auto``: cuda when a GPU is at hand, else cpu. Raise ValueError for a device this machine lacks."""
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    try:
        torch.empty(0, device=device)
    except (RuntimeError, AssertionError) as error:
        raise ValueError(f"engine.device={device!r} is not available here ({error}); use cpu or auto") from None
    return device


def choose_actions(
    q: NDArray[np.float32], explore: NDArray[np.float64], keys: NDArray[np.uint32], boltzmann: bool
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The kernels' ``act`` on Q-values [agents, actions]: Boltzmann (inverse CDF of softmax(Q / T)) or
    epsilon-greedy, from each agent's EXPLORE key of this step. Returns (actions, greedy actions)."""
    rows = np.arange(len(q))
    best = np.zeros(len(q), dtype=np.int64)
    for a in range(1, q.shape[1]):  # the first maximum, as the kernels pick it
        best = np.where(q[:, a] > q[rows, best], a, best)
    if boltzmann:
        weights = np.exp((q.astype(np.float64) - q[rows, best][:, None]) / explore[:, None])
        threshold = unit_floats(keys, 0) * weights.sum(axis=1)
        return (threshold[:, None] > np.cumsum(weights[:, :-1], axis=1)).sum(axis=1), best
    random = below(keys, 1, q.shape[1])
    return np.where(unit_floats(keys, 0) < explore, random, best), best


def first_max(q: torch.Tensor) -> torch.Tensor:
    """``torch.argmax(q, dim=-1)`` (the first maximum; a NaN above any number), action by action: argmax's
    reduction over a short last dimension is several times slower on CPU."""
    best, top = torch.zeros(q.shape[:-1], dtype=torch.long, device=q.device), q[..., 0]
    for a in range(1, q.shape[-1]):
        take = (q[..., a] <= top).logical_not_().logical_and_(top == top)  # greater, or a NaN over a number
        best.masked_fill_(take, a)
        if a < q.shape[-1] - 1:
            top = torch.where(take, q[..., a], top)
    return best


class TorchPopulation(PopulationState):
    """The shared arrays, and each agent's online and target networks and Adam moments as flat tensor rows."""

    def __init__(self, shared: SharedSpec, agents: Sequence[AgentSpec], obs_size: int, n_actions: int) -> None:
        super().__init__(shared, agents, obs_size, n_actions, extra_columns=n_actions)  # + the Q_target cache
        self.device = torch.device(shared.device)
        if self.device.type == "cpu":
            torch.set_num_threads(1)  # tiny matrices: one thread is far faster
        network = build_network(shared.network, obs_size, n_actions)
        initial = keras_init(network, self.seeds)
        self.layout = [(name, value.shape[1:]) for name, value in initial.items()]
        self._views, end = [], 0  # each parameter's columns in a row: (name, start, end, shape)
        for name, shape in self.layout:
            start, end = end, end + math.prod(shape)
            self._views.append((name, start, end, shape))
        flat = np.concatenate([value.reshape(len(self.seeds), -1) for value in initial.values()], axis=1)
        self.params = torch.tensor(flat, device=self.device)  # online networks [n, P]
        self.target = self.params.clone()
        self.adam_m, self.adam_v = torch.zeros_like(self.params), torch.zeros_like(self.params)
        self._is_mlp = type(network) is MLP
        self._module = copy.deepcopy(network).to("meta")
        self._q = vmap(lambda params, x: functional_call(self._module, params, (x,)))
        b1, b2 = np.float32(shared.adam_betas[0]), np.float32(shared.adam_betas[1])
        self._adam = (float(b1), float(np.float32(1) - b1), float(b2), float(np.float32(1) - b2))
        self._adam_eps = float(np.float32(shared.adam_eps))

    def unflatten(self, flat: torch.Tensor) -> dict[str, torch.Tensor]:
        """The module's parameters as views of the rows ``flat`` [agents, P]: name -> [agents, *shape]."""
        return {name: flat[:, start:end].view(-1, *shape) for name, start, end, shape in self._views}

    def q_values(self, flat: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """Q(x, .) [agents, samples, actions] of the networks ``flat`` [agents, P] on x [agents, samples, obs]."""
        if flat.shape[0] == 1:  # one agent would take other CPU kernels (matrix-vector for 1-unit layers): pad to 2
            return self.q_values(torch.cat([flat, flat]), torch.cat([x, x]))[:1]
        if not self._is_mlp:
            return self._q(self.unflatten(flat), x)
        return self._mlp(self._layers(flat), x)

    def _layers(self, flat: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """The MLP's layers as views of the rows ``flat`` [agents, P]: (weight [agents, out, in], bias [agents, 1,
        out]) per layer."""
        params = list(self.unflatten(flat).values())
        return [(w, b.unsqueeze(1)) for w, b in zip(params[0::2], params[1::2], strict=True)]

    @staticmethod
    def _mlp(
        layers: list[tuple[torch.Tensor, torch.Tensor]], x: torch.Tensor, hidden: list[torch.Tensor] | None = None
    ) -> torch.Tensor:
        """The MLP on x [agents, samples, obs] as batched matrix products: the same numbers as vmap's, without its
        per-call overhead (README: about 2x faster over the paper's grid). Appends each hidden layer's output to
        ``hidden``."""
        for k, (w, b) in enumerate(layers):
            x = torch.baddbmm(b, x, w.transpose(1, 2))
            if k < len(layers) - 1:
                x = x.relu_()
                if hidden is not None:
                    hidden.append(x)
        return x

    def _tensor(self, array: NDArray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(array)).to(self.device)

    def _rows(self, state: torch.Tensor, agents: NDArray[np.int64]) -> torch.Tensor:
        """The rows of ``agents`` (ascending, as ``running`` keeps them) of a state tensor: a view when they are a
        range, else a copy."""
        if len(agents) and agents[-1] - agents[0] == len(agents) - 1:
            return state[agents[0] : agents[-1] + 1]
        return state.index_select(0, self._tensor(agents))

    def act(self, step: int) -> None:
        agents = self.running_now
        with torch.no_grad():
            q = self.q_values(self._rows(self.params, agents), self._tensor(self.obs[agents])[:, None, :])
        q = q[:, 0].cpu().numpy()
        e = np.minimum(self.episode[agents], self.shared.episodes - 1)
        keys = stream_keys(self.seeds[agents], Stream.EXPLORE, step)
        boltzmann = self.shared.exploration == "boltzmann"
        self.actions[agents], best = choose_actions(q, self.schedule[agents, e], keys, boltzmann)
        self.max_q[agents] = q[np.arange(len(agents)), best]

    def remember_and_learn(self, step: int) -> None:
        running = self.running_now
        agents = running[~self.reset_step[running]]  # a reset step returns the next first observation
        o, slot = self.obs_size, self.write[agents]
        new = np.empty((len(agents), self.transition), dtype=np.float32)  # the transitions, written at once
        new[:, :o], new[:, o : 2 * o] = self.obs[agents], self.next_obs[agents]
        new[:, 2 * o], new[:, 2 * o + 1] = self.actions[agents], self.reward[agents]
        new[:, 2 * o + 2] = self.terminated[agents] | (self.truncated[agents] & self.truncation_as_terminal[agents])
        if len(agents):  # Q_target(s', .) of the new transition: the target network is fixed until the next sync
            with torch.no_grad():
                cached = self.q_values(self._rows(self.target, agents), self._tensor(new[:, None, o : 2 * o]))
            new[:, 2 * o + 3 :] = cached[:, 0].cpu().numpy()
        self.memory[agents, slot] = new
        self.write[agents] = (slot + 1) % self.capacity[agents]
        self.stored[agents] += 1
        learners = agents[self.learning[agents]]
        self.ep_return[learners] += self.reward[learners]
        self.ep_length[learners] += 1
        self.ep_max_q[learners] += self.max_q[learners]
        for width in np.unique(self.fit_batch_size[learners]):
            self._fit(learners[self.fit_batch_size[learners] == width], int(width), step)

    def _fit(self, agents: NDArray[np.int64], width: int, step: int) -> None:
        """Sample each agent's minibatch, compute its targets (eq. 3, with the weights before this step; again before
        each chunk for ``chunk_targets``), then fit "one epoch": an Adam step per chunk of ``width`` samples,
        Keras' MSE (or Huber) over all outputs. The agents' networks and moments are gathered once, most chunks
        first, so that each chunk's step updates a prefix of them in place."""
        batch = self.batch_size[agents]
        order = np.argsort(-batch, kind="stable")  # the most chunks first: chunk k's agents are a prefix
        agents, batch = agents[order], batch[order]
        chunks = -(-batch // width)
        counts = [int((chunks > k).sum()) for k in range(int(chunks[0]))]  # agents with a chunk k
        slots = np.zeros((len(agents), int(batch[0])), dtype=np.int64)
        for size in np.unique(batch):  # one minibatch size at a time: no draws past an agent's minibatch
            group = batch == size
            seeds, capacity = self.seeds[agents[group]], self.capacity[agents[group]]
            slots[group, :size] = sample_slots(seeds, step, capacity, size, self.shared.sample_with_replacement)
        # one row per (agent, chunk), chunk by chunk: chunk k of every agent that has one is one contiguous block
        pair_agent = np.concatenate([np.arange(count) for count in counts])
        pair_chunk = np.repeat(np.arange(len(counts)), counts)
        position = pair_chunk[:, None] * width + np.arange(width)[None, :]
        real = position < batch[pair_agent, None]
        picked = slots[pair_agent[:, None], np.where(real, position, 0)]
        owner = agents[pair_agent]
        memory = self.memory.reshape(-1, self.transition)
        samples = self._tensor(memory.take(owner[:, None] * self.memory.shape[1] + picked, axis=0))
        o = self.obs_size
        obs, next_obs = samples[..., :o], samples[..., o : 2 * o]
        taken = samples[..., 2 * o].long()[..., None]
        reward, terminal, q_next = samples[..., 2 * o + 1], samples[..., 2 * o + 2], samples[..., 2 * o + 3 :]
        index = self._tensor(agents)
        # this step's networks and moments, fitted in place, chunk k on the first counts[k] rows
        params, adam_m, adam_v = (state.index_select(0, index) for state in (self.params, self.adam_m, self.adam_v))
        layers = self._layers(params) if self._is_mlp else []
        y = self._targets(owner, params.index_select(0, self._tensor(pair_agent)), next_obs, reward, terminal, q_next)
        weight = np.minimum(batch[pair_agent] - pair_chunk * width, width) * self.n_actions
        weight = self._tensor(np.where(real, 1.0 / weight[:, None], 0.0).astype(np.float32))
        huber = self._tensor(self.huber[owner])[:, None]
        # Keras' rate with the bias correction, per chunk k and agent (its step count at chunk k: t + k + 1)
        t = (self.adam_t[None, agents] + np.arange(1, len(counts) + 1)[:, None]).astype(np.float64)
        beta1, beta2 = self.shared.adam_betas
        rates = self._tensor((self.lr[agents] * np.sqrt(1.0 - beta2**t) / (1.0 - beta1**t)).astype(np.float32))
        start = 0
        for k, count in enumerate(counts):
            rows = slice(start, start + count)
            start += count
            again = np.flatnonzero(self.chunk_targets[agents[:count]]) if k else []  # predicted again first
            if len(again):
                block = again + rows.start
                y[block] = self._targets(
                    agents[again], params[again], next_obs[block], reward[block], terminal[block], q_next[block]
                )
            self._adam_step(
                agents[:count],
                (params[:count], adam_m[:count], adam_v[:count], rates[k, :count]),
                [(w[:count], b[:count]) for w, b in layers],
                (obs[rows], taken[rows], y[rows], weight[rows], huber[rows]),
            )
        self.adam_t[agents] += chunks
        self.ep_grad_steps[agents] += chunks
        for state, fitted in zip((self.params, self.adam_m, self.adam_v), (params, adam_m, adam_v), strict=True):
            state.index_copy_(0, index, fitted)

    def _targets(
        self,
        owner: NDArray[np.int64],
        online: torch.Tensor,
        next_obs: torch.Tensor,
        reward: torch.Tensor,
        terminal: torch.Tensor,
        q_next: torch.Tensor,
    ) -> torch.Tensor:
        """Eq. 3 for samples [pairs, width] of the ``owner`` agents, with their ``online`` networks [pairs, P]: the
        online network picks a', the target network evaluates it (``q_next``: the cached Q_target(s', .)); DQN's
        target lets the target network pick a' as well."""
        gamma = self._tensor(self.gamma[owner])[:, None]
        with torch.no_grad():
            pick = q_next
            double = self.double_q[owner]
            if double.all():
                pick = self.q_values(online, next_obs)
            elif double.any():
                pick = torch.where(self._tensor(double)[:, None, None], self.q_values(online, next_obs), q_next)
            return reward + gamma * (1.0 - terminal) * q_next.gather(2, first_max(pick)[..., None])[..., 0]

    def _adam_step(
        self,
        agents: NDArray[np.int64],
        state: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
        layers: list[tuple[torch.Tensor, torch.Tensor]],
        chunk: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
    ) -> None:
        """One Adam step of Keras (eps added to sqrt(v), the bias correction in the rate) for each of ``agents`` on
        its chunk (obs, taken, y, weight, huber): ``state``, their networks and Adam moments [agents, P], updated in
        place, and their rates [agents]; ``layers``, an MLP's layers as views of the networks. Adds the chunk's loss
        to the episode's."""
        params, m, v, rate = state
        obs, taken, y, weight, huber = chunk
        any_huber = bool(self.huber[agents].any())
        if self._is_mlp:
            loss, grad = self._mlp_loss_and_grad(layers, obs, taken, y, weight, huber if any_huber else None)
        else:
            leaf = params.detach().requires_grad_()
            q = self.q_values(leaf, obs).gather(2, taken)[..., 0]
            error = q - y
            per_sample = error * error
            if any_huber:
                per_sample = torch.where(huber, functional.huber_loss(q, y, reduction="none"), per_sample)
            loss = (weight * per_sample).sum(dim=1)
            (grad,) = torch.autograd.grad(loss.sum(), leaf)
            loss = loss.detach()
        b1, one_minus_b1, b2, one_minus_b2 = self._adam
        m.mul_(b1).add_(grad, alpha=one_minus_b1)
        v.mul_(b2).add_(grad * grad, alpha=one_minus_b2)
        params.sub_(rate[:, None].mul(m).div_(v.sqrt().add_(self._adam_eps)))
        self.ep_loss[agents] += loss.cpu().numpy()

    def _mlp_loss_and_grad(
        self,
        layers: list[tuple[torch.Tensor, torch.Tensor]],
        obs: torch.Tensor,
        taken: torch.Tensor,
        y: torch.Tensor,
        weight: torch.Tensor,
        huber: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Each agent's chunk loss [agents] and its gradient [agents, P] for the MLP, forward and backward as
        batched matrix products by hand: the graph is too small for autograd's per-call overhead to pay off.
        The loss is sum_s weight_s l(Q(s, a_s) - y_s), l = MSE's e^2 or Huber's; only the taken action has an
        error, as in Keras' loss over all outputs with the other targets set to their predictions."""
        if len(obs) == 1:  # one agent would take other CPU kernels for 1-unit layers: pad to two, as q_values
            loss, grad = self._mlp_loss_and_grad([(torch.cat([w, w]), torch.cat([b, b])) for w, b in layers],
                                                 *(torch.cat([t, t]) for t in (obs, taken, y, weight)),
                                                 None if huber is None else torch.cat([huber, huber]))  # fmt: skip
            return loss[:1], grad[:1]
        activations = [obs]
        x = self._mlp(layers, obs, activations)
        q = x.gather(2, taken)[..., 0]
        error = q - y
        per_sample, slope = error * error, 2 * error
        if huber is not None:
            per_sample = torch.where(huber, functional.huber_loss(q, y, reduction="none"), per_sample)
            slope = torch.where(huber, error.clamp(-1.0, 1.0), slope)
        loss = (weight * per_sample).sum(dim=1)
        delta = torch.zeros_like(x).scatter_(2, taken, (weight * slope).unsqueeze(2))  # dL/dQ
        grads: list[torch.Tensor] = []
        for k in range(len(layers) - 1, -1, -1):
            grads = [torch.bmm(delta.transpose(1, 2), activations[k]).flatten(1), delta.sum(dim=1), *grads]
            if k:  # times ReLU's slope, 1.0 or 0.0 (as a float mask: faster than a bool one, the same numbers)
                delta = torch.bmm(delta, layers[k][0]).mul_(
                    torch.gt(activations[k], 0, out=torch.empty_like(activations[k]))
                )
        return loss, torch.cat(grads, dim=1)

    def sync_targets(self, agents: NDArray[np.int64]) -> None:
        """Copy the online weights to the target networks of ``agents``, and refresh their cached Q_target(s', .)
        over every stored transition, in blocks of REFRESH_ROWS rows (a fixed shape per agent, so the values do not
        depend on the population)."""
        index = self._tensor(agents)
        self.target[index] = self.params[index]
        count = np.minimum(self.stored[agents], self.capacity[agents])
        blocks = -(-count // REFRESH_ROWS)
        if not blocks.any():
            return
        owner = np.repeat(agents, blocks)
        first = np.concatenate([np.arange(b) for b in blocks]) * REFRESH_ROWS
        rows = first[:, None] + np.arange(REFRESH_ROWS)[None, :]
        inside = rows < np.repeat(count, blocks)[:, None]
        rows = np.where(inside, rows, 0)
        o = self.obs_size
        with torch.no_grad():
            q = self.q_values(
                self.target[self._tensor(owner)], self._tensor(self.memory[owner[:, None], rows, o : 2 * o])
            )
        q = q.cpu().numpy()
        self.memory[np.broadcast_to(owner[:, None], rows.shape)[inside], rows[inside], 2 * o + 3 :] = q[inside]

    def weights(self, agent: int) -> dict[str, NDArray[np.float32]]:
        return {name: p[0].cpu().numpy().copy() for name, p in self.unflatten(self.params[agent : agent + 1]).items()}
