"""A config as plain dicts and lists, fast: the one module that reads OmegaConf's nodes' internals.

``OmegaConf.to_container`` checks every node through OmegaConf's public accessors: about 3 ms for a job's config
with its hydra node, 25 s for a 7,600-job sweep's ``.hydra`` files and as long again for its plan. ``plain``
reads the nodes' contents directly, about ten times faster, with the same result (``tests/test_config.py``
compares the two on every preset and on generated configs, and fails if OmegaConf's internals change).
"""

from __future__ import annotations

from enum import Enum
from typing import Any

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
