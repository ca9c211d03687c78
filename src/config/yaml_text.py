"""YAML of many configs that share most of their entries, each distinct entry dumped once."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


class YamlCache:
    """``dump`` (a block-style YAML dumper) of many mappings that share most of their entries. In block style a
    mapping's text is its entries' texts one after another, so an entry equal to one seen before at the same place
    (the same ``repr``: ``True``, ``1`` and ``1.0`` differ) reuses that text; at most ``variants`` texts are kept
    per place."""

    def __init__(self, dump: Callable[[Any], str], variants: int = 64) -> None:
        self.dump = dump
        self.variants = variants
        self.texts: dict[tuple, dict[str, str]] = {}

    def text(self, mapping: dict) -> str:
        """``dump(mapping)``."""
        return self.entries(mapping) if mapping else self.dump(mapping)

    def entries(self, mapping: dict, under: tuple[str, ...] = ()) -> str:
        """The text of a non-empty ``mapping``'s entries, nested in the keys ``under`` (their lines left out)."""
        return "".join(self._entry(under, key, value) for key, value in mapping.items())

    def _entry(self, under: tuple[str, ...], key: Any, value: Any) -> str:
        seen = self.texts.setdefault((under, key), {})
        identity = repr(value)
        if identity not in seen:
            nested: Any = {key: value}
            for outer in reversed(under):
                nested = {outer: nested}
            text = self.dump(nested).split("\n", len(under))[-1]  # without the lines of the keys it is nested in
            if len(seen) >= self.variants:
                return text
            seen[identity] = text
        return seen[identity]
