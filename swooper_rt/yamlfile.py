"""YAML for config and scenario files: bounded, and strict where PyYAML is lenient.

- size: at most :data:`MAX_YAML_BYTES` (a read of a FIFO, a device or a huge file is
  refused before it starts, :mod:`swooper_rt.files`);
- nesting: at most :data:`MAX_DEPTH` levels (PyYAML recurses per level: 100 k levels
  were a ``RecursionError``) and at most :data:`MAX_NODES` nodes (a config has a few
  hundred; a 5 MB list took PyYAML 56 s and 877 MB);
- a key repeated in one mapping is an error naming the key and its line (PyYAML keeps the
  last one silently: a second ``safety:`` section replaced the first);
- numbers as YAML 1.2 reads them: ``1e9`` and ``1E-3`` are floats (YAML 1.1, PyYAML's
  default, reads a float without a dot as a string).

Errors are :class:`YamlRefused` with a one-line message (the caller adds the file name).
"""

from __future__ import annotations

import re
from typing import Any

import yaml

MAX_YAML_BYTES = 256 * 1024
"""Largest config or scenario file read (bytes); the shipped ones are below 4 kB."""
MAX_DEPTH = 32
"""Deepest nesting of mappings and lists."""
MAX_NODES = 10000
"""Most YAML nodes (scalars, lists, mappings) in one file."""


class YamlRefused(ValueError):
    """A YAML document that is not loaded; ``line`` is 1-based (0 when unknown)."""

    def __init__(self, message: str, line: int = 0, key: str = "") -> None:
        self.line = line
        self.key = key
        """The repeated key, for a repeated key."""
        super().__init__(message if not line else f"{message} (line {line})")


_FLOAT_12 = re.compile(
    r"""^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""",
    re.X,
)


class StrictLoader(yaml.SafeLoader):
    """SafeLoader with the limits and rules of this module."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        self._nodes += 1
        if self._nodes > MAX_NODES:
            raise YamlRefused(f"more than {MAX_NODES} values", self._line())
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise YamlRefused(f"nested deeper than {MAX_DEPTH} levels", self._line())
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def _line(self) -> int:
        mark = getattr(self.peek_event(), "start_mark", None) if self.check_event() else None
        return mark.line + 1 if mark is not None else 0

    def construct_mapping(self, node: Any, deep: bool = False) -> dict:
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                first = seen.get(key)
            except TypeError:  # an unhashable key: let SafeLoader say so
                continue
            line = key_node.start_mark.line + 1
            if first is not None:
                raise YamlRefused(f"repeated key {key!r} (first at line {first})", line, str(key))
            seen[key] = line
        return super().construct_mapping(node, deep)


StrictLoader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_12, list("-+0123456789."))


def load_yaml(text: str) -> Any:
    """Parse one YAML document under the rules of this module."""
    if len(text.encode("utf-8", "surrogatepass")) > MAX_YAML_BYTES:
        raise YamlRefused(f"larger than {MAX_YAML_BYTES} bytes")
    loader = StrictLoader(text)
    try:
        return loader.get_single_data()
    except RecursionError:
        raise YamlRefused(f"nested deeper than {MAX_DEPTH} levels") from None
    finally:
        loader.dispose()
