"""Splitting agents into parts of about equal cost (pure: specs in, indices out)."""

from __future__ import annotations

from collections.abc import Sequence

from src.engine.spec import AgentSpec, SharedSpec


def agent_cost(agent: AgentSpec) -> int:
    """An agent's training cost per environment step, roughly: its minibatch, plus the state it acts on."""
    return agent.batch_size + 1


def population_cost(shared: SharedSpec, agents: Sequence[AgentSpec]) -> int:
    """Roughly proportional to the time a population takes: episodes x weights x per-step cost of its agents."""
    sizes = [4, *shared.network.hidden_sizes, 2]
    weights = sum((a + 1) * b for a, b in zip(sizes[:-1], sizes[1:], strict=True))
    return shared.episodes * weights * sum(agent_cost(a) for a in agents)


def balanced_split(agents: Sequence[AgentSpec], parts: int, groups: Sequence | None = None) -> list[list[int]]:
    """Indices of ``agents`` in ``parts`` parts of about equal cost, largest first to the lightest part; among equal
    costs by seed, so that each seed's agents spread over the parts. (Agents with one seed share its random
    streams, and so, across settings, much of their luck and their episode lengths: the paper's grid at 50 episodes
    split by cost alone put the odd seeds in one part, 2 % more work than the other.)

    Agents with the same ``groups`` entry (e.g. the seeds of one Optuna trial) stay in one part;
    a None entry groups nothing.
    """
    keys = list(groups) if groups is not None else [None] * len(agents)
    members: dict = {}
    for i, key in enumerate(keys):
        members.setdefault(("agent", i) if key is None else ("group", key), []).append(i)
    cost = {key: sum(agent_cost(agents[i]) for i in group) for key, group in members.items()}
    split: list[list[int]] = [[] for _ in range(max(1, min(parts, len(members))))]
    loads = [0] * len(split)
    seed = {key: min(agents[i].seed for i in group) for key, group in members.items()}
    for key in sorted(members, key=lambda k: (-cost[k], seed[k])):  # largest first, to the least loaded part
        k = loads.index(min(loads))
        split[k] += members[key]
        loads[k] += cost[key]
    return [sorted(part) for part in split]
