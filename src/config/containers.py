"""A config as plain dicts and lists, and a copy of a config, fast: the one module that reads and writes
OmegaConf's nodes' internals.

``OmegaConf.to_container`` checks every node through OmegaConf's public accessors: about 3 ms for a job's config
with its hydra node, 25 s for a 7,600-job sweep's ``.hydra`` files and as long again for its plan. ``plain``
reads the nodes' contents directly, about ten times faster, with the same result (``tests/test_config.py``
compares the two on every preset and on generated configs, and fails if OmegaConf's internals change).
``copied`` copies a config's nodes directly, 1.8 times faster than a pickle round trip (the fastest public copy),
with the same result (``tests/test_config.py`` again, which also fails if OmegaConf's nodes get another attribute).
"""

from __future__ import annotations

from collections import defaultdict
from enum import Enum
from typing import Any, TypeVar

from omegaconf import DictConfig, ListConfig
from omegaconf.base import Node


def plain(node: Node, resolve: bool = False, without: tuple[str, ...] = ()) -> Any:
    """``OmegaConf.to_container(node, resolve=resolve, enum_to_str=True)``: missing values stay ``"???"``, and
    without ``resolve`` interpolations stay strings. ``without``: keys of a dict config left out (not resolved)."""
    if isinstance(node, DictConfig | ListConfig):
        content = node._content
        if isinstance(content, str) and resolve and node._is_interpolation():
            return plain(node._dereference_node(), resolve)
        if content is None or isinstance(content, str):  # None, missing, or an interpolation left as it is
            return content
        if isinstance(content, list):
            return [plain(item, resolve) for item in content]
        return {
            (key.name if isinstance(key, Enum) else key): plain(item, resolve)
            for key, item in content.items()
            if key not in without
        }
    value = node._value()
    if isinstance(value, str) and resolve and node._is_interpolation():
        resolved = node._dereference_node()
        if isinstance(resolved, DictConfig | ListConfig):
            return plain(resolved, resolve)
        value = resolved._value()
    return value.name if isinstance(value, Enum) else value


N = TypeVar("N", bound=Node)
_new = object.__new__


def copied(node: N, parent: Node | None = None) -> N:
    """A copy of ``node`` under ``parent``, as ``pickle.loads(pickle.dumps(node))`` makes it: every node copied with
    its own metadata (its flags, the resolvers' cache), the leaves' values (immutable) shared."""
    new = _new(node.__class__)
    state = new.__dict__
    state.update(node.__dict__)
    metadata = _new(state["_metadata"].__class__)
    fields = metadata.__dict__
    fields.update(state["_metadata"].__dict__)
    fields["flags"] = fields["flags"].copy()
    fields["resolver_cache"] = defaultdict(dict, {k: v.copy() for k, v in fields["resolver_cache"].items()})
    state["_metadata"], state["_parent"], state["_flags_cache"] = metadata, parent, None
    content = state.get("_content")
    if content.__class__ is dict:
        state["_content"] = {key: copied(child, new) for key, child in content.items()}
    elif content.__class__ is list:
        state["_content"] = [copied(child, new) for child in content]
    return new
