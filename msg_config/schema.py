"""Declarative parameter tables: one entry per parameter feeds validation, the ROS parameter
descriptors and the tables of docs/parameters.md; the rules spanning several parameters of a
table (:class:`Rule`) sit beside it in a :class:`Table` and are checked wherever a
:class:`ParamSet` of the table is made (the nodes' declare step, the parameter-file loader,
the cores). No rclpy here; the nodes turn a :class:`Param` into a ``ParameterDescriptor``."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping


class ParameterError(ValueError):
    """A parameter value is rejected; the message says why."""


@dataclass(frozen=True)
class Param:
    """One parameter: its default fixes the type (float, int, str, bool, a list of floats, or
    a tuple of strings: ``str[]``).

    ``low``/``high`` bound a number or every element of a list; ``lengths`` lists the allowed
    list lengths (empty: any non-empty length); ``choices`` restricts a string;
    ``read_only`` parameters cannot change while a node runs; ``unit`` is the SI unit of the
    value (of a list: one for every element, or one per element, comma-separated). A
    ``str[]`` parameter whose default is the empty tuple also accepts an empty list (its node
    derives the value, e.g. names from the number of arms); its names must be non-empty and
    distinct.
    """

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    lengths: tuple[int, ...] = ()
    choices: tuple[str, ...] = ()
    read_only: bool = False
    unit: str = ""

    @property
    def kind(self) -> str:
        if isinstance(self.default, bool):
            return "bool"
        if isinstance(self.default, int):
            return "int"
        if isinstance(self.default, float):
            return "float"
        if isinstance(self.default, str):
            return "str"
        if isinstance(self.default, tuple):
            return "str[]"
        return "float[]"

    def validate(self, value: Any) -> Any:
        """Return ``value`` normalised to this parameter's type, or raise ParameterError."""
        kind = self.kind
        if kind == "bool":
            if not isinstance(value, bool):
                raise ParameterError(f"{self.name}: expected a bool, got {value!r}")
            return value
        if kind == "str":
            if not isinstance(value, str):
                raise ParameterError(f"{self.name}: expected a string, got {value!r}")
            if self.choices and value not in self.choices:
                raise ParameterError(f"{self.name}: {value!r} is not one of {list(self.choices)}")
            return value
        if kind in ("int", "float"):
            return self._number(value, kind == "int")
        if kind == "str[]":
            return self._strings(value)
        if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
            raise ParameterError(f"{self.name}: expected a list of numbers, got {value!r}")
        values = [self._number(v, False) for v in value]
        if not values or (self.lengths and len(values) not in self.lengths):
            allowed = list(self.lengths) if self.lengths else "non-empty"
            raise ParameterError(f"{self.name}: length {len(values)} not allowed ({allowed})")
        return values

    def _strings(self, value: Any) -> tuple[str, ...]:
        if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
            raise ParameterError(f"{self.name}: expected a list of strings, got {value!r}")
        values = tuple(value)
        if not all(isinstance(v, str) and v for v in values):
            raise ParameterError(f"{self.name}: expected non-empty strings, got {list(values)}")
        if len(set(values)) != len(values):
            raise ParameterError(f"{self.name}: repeated entries in {list(values)}")
        if not values and self.default:
            raise ParameterError(f"{self.name}: must not be empty")
        if values and self.lengths and len(values) not in self.lengths:
            raise ParameterError(f"{self.name}: length {len(values)} not allowed "
                                 f"({list(self.lengths)})")
        return values

    def _number(self, value: Any, integral: bool):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{self.name}: expected a number, got {value!r}")
        if integral and not isinstance(value, int):
            raise ParameterError(f"{self.name}: expected an integer, got {value!r}")
        if not math.isfinite(value):
            raise ParameterError(f"{self.name}: {value!r} is not finite")
        if self.low is not None and value < self.low:
            raise ParameterError(f"{self.name}: {value!r} below the minimum {self.low}")
        if self.high is not None and value > self.high:
            raise ParameterError(f"{self.name}: {value!r} above the maximum {self.high}")
        return int(value) if integral else float(value)


@dataclass(frozen=True)
class Rule:
    """A rule spanning parameters ``names``: ``check(values)`` returns the one-line error
    message when ``values`` (a mapping holding at least ``names``, each valid on its own)
    break it, else None. ``text`` states the rule for the documentation."""

    names: tuple[str, ...]
    text: str
    check: Callable[[Mapping[str, Any]], str | None]

    def enforce(self, values: Mapping[str, Any]) -> None:
        """Raise ParameterError with the rule's message if ``values`` break it."""
        message = self.check(values)
        if message:
            raise ParameterError(message)


class Table(tuple):
    """A parameter table: a tuple of :class:`Param` with the :class:`Rule` entries that span
    its parameters in :attr:`rules` (a plain tuple of Params is a table without rules)."""

    rules: tuple[Rule, ...]

    def __new__(cls, params: Iterable[Param], rules: Iterable[Rule] = ()) -> "Table":
        self = super().__new__(cls, params)
        self.rules = tuple(rules)
        names = {p.name for p in self}
        for rule in self.rules:
            missing = sorted(set(rule.names) - names)
            if missing:
                raise ValueError(f"rule {rule.text!r} names {missing}, not in its table")
        return self


def rules_of(table: tuple[Param, ...]) -> tuple[Rule, ...]:
    """The rules of ``table`` (none for a plain tuple)."""
    return getattr(table, "rules", ())


def runtime_names(table: tuple[Param, ...]) -> tuple[str, ...]:
    """The names of ``table`` that may change while a node runs (not ``read_only``)."""
    return tuple(p.name for p in table if not p.read_only)


class ParamSet(Mapping):
    """Validated values of a parameter table, readable as ``p.name`` or ``p["name"]``: every
    value by its :class:`Param`, then the table's rules."""

    def __init__(self, table: tuple[Param, ...], overrides: Mapping[str, Any] | None = None):
        self._table = table
        self.table = {p.name: p for p in table}
        overrides = dict(overrides or {})
        unknown = sorted(set(overrides) - set(self.table))
        if unknown:
            raise ParameterError(f"unknown parameter(s) {unknown}")
        self._values = {name: p.validate(overrides.get(name, p.default))
                        for name, p in self.table.items()}
        for rule in rules_of(table):
            rule.enforce(self._values)

    def __getitem__(self, name: str) -> Any:
        return self._values[name]

    def __getattr__(self, name: str) -> Any:
        try:
            return self.__dict__["_values"][name]
        except KeyError:
            raise AttributeError(name) from None

    def __iter__(self):
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def replace(self, **changes) -> "ParamSet":
        """A copy with some values changed (validated)."""
        return type(self)(self._table, {**self._values, **changes})

    def as_dict(self) -> dict[str, Any]:
        return dict(self._values)


def integer_for_float(name: str) -> str:
    """The one message for a YAML integer given for a float parameter (files and nodes)."""
    return (f"{name}: an integer where a float is expected; write it with a decimal point "
            f"(20.0, not 20; [20.0, 20.0], not [20, 20]): ROS 2 types a parameter by its YAML "
            f"form, so the nodes refuse it")


def namespace_prefix(namespace: str | None) -> str:
    """A namespace as the prefix of a fully qualified name: ``"/pair1"`` for ``pair1`` or
    ``/pair1/``, ``""`` for None (the root)."""
    return "/" + namespace.strip("/") if namespace else ""


def node_section(node_name: str, namespace: str | None = None) -> str:
    """The key of node ``node_name``'s section in a parameter file: its name, or under a
    namespace its fully qualified name (a plain ``simulator:`` section is ``/simulator``'s)."""
    return f"{namespace_prefix(namespace)}/{node_name}" if namespace else node_name


def markdown_table(table: tuple[Param, ...], rules: Iterable[str] = ()) -> str:
    """The Markdown table of a parameter table, followed by the list of ``rules`` (text)."""
    rows = ["| name | type | unit | default | range | description |",
            "|---|---|---|---|---|---|"]
    for p in table:
        bounds = ", ".join(p.choices) if p.choices else (
            f"[{'-inf' if p.low is None else p.low}, {'inf' if p.high is None else p.high}]"
            if p.kind not in ("str", "bool", "str[]") else "")
        if p.lengths:
            bounds += f" length {'/'.join(map(str, p.lengths))}"
        ro = " (read-only)" if p.read_only else ""
        default = list(p.default) if p.kind == "str[]" else p.default
        rows.append(f"| `{p.name}` | {p.kind} | {p.unit} | `{default}` | {bounds} | "
                    f"{p.description}{ro} |")
    items = [f"* {text}" for text in rules]
    return "\n".join(rows + (["", "Rules:", ""] + items if items else []))
