"""YAML of many configs that share most of their entries, each distinct entry dumped once."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

PROBE = "probe"  # a nested mapping's one key, to find the line its parent's key takes


class YamlCache:
    """``dump`` (a block-style YAML dumper) of many mappings that share most of their entries. In block style a
    mapping's text is its entries' texts one after another, and a non-empty nested mapping's text its key's line
    then its own entries', so an entry equal to one seen before at the same place (the same ``repr``: ``True``,
    ``1`` and ``1.0`` differ) reuses that text, and of a mapping that differs only the entries that differ are
    dumped; at most ``variants`` texts are kept per place."""

    def __init__(self, dump: Callable[[Any], str], variants: int = 64) -> None:
        self.dump = dump
        self.variants = variants
        self.texts: dict[tuple, dict[str, str]] = {}
        self.key_lines: dict[tuple, str | None] = {}

    def text(self, mapping: dict) -> str:
        """``dump(mapping)``."""
        return self.entries(mapping) if mapping else self.dump(mapping)

    def entries(self, mapping: dict, under: tuple[str, ...] = ()) -> str:
        """The text of a non-empty ``mapping``'s entries, nested in the keys ``under`` (their lines left out)."""
        return "".join(self._entry(under, key, value) for key, value in mapping.items())

    def _nested(self, under: tuple[str, ...], key: Any, value: Any) -> str:
        """The text of entry ``key: value`` nested in the keys ``under``, without their lines."""
        nested: Any = {key: value}
        for outer in reversed(under):
            nested = {outer: nested}
        return self.dump(nested).split("\n", len(under))[-1]

    def _key_line(self, under: tuple[str, ...], key: Any) -> str | None:
        """The line of ``key`` above a non-empty nested mapping, or None where the dumper writes such a key
        otherwise (a long key, a complex one)."""
        if (under, key) not in self.key_lines:
            text = self._nested(under, key, {PROBE: 0})
            line, _, rest = text.partition("\n")
            nested = self._nested((*under, key), PROBE, 0)
            self.key_lines[under, key] = line + "\n" if line.endswith(":") and rest == nested else None
        return self.key_lines[under, key]

    def _entry(self, under: tuple[str, ...], key: Any, value: Any) -> str:
        if isinstance(value, dict) and value:
            line = self._key_line(under, key)
            if line is not None:
                return line + self.entries(value, (*under, key))
        seen = self.texts.setdefault((under, key), {})
        identity = repr(value)
        if identity not in seen:
            text = self._nested(under, key, value)
            if len(seen) >= self.variants:
                return text
            seen[identity] = text
        return seen[identity]
