"""Typed settings from strings: dotted-path overrides (`--set section.field=value`) applied to frozen
dataclasses, values parsed to the field's type, numbers checked against declared ranges. The policy
profiles (`mbabench.profiles`) and the learned experts' settings (`mbabench.experts.settings`) are
resolved by this one machinery, so both refuse a bad value with the same one-line error."""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any

from mbabench.constants import MAX_SEED
from mbabench.errors import MbabenchError

def parse_value(value: Any, typ: Any, path: str) -> Any:
    """Turn a CLI string (or a Python value) into `typ`, or raise naming the field."""
    origin = typing.get_origin(typ)
    args = typing.get_args(typ)
    if origin in (typing.Union, getattr(types, "UnionType", None)):
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null")):
            if type(None) in args:
                return None
        inner = [a for a in args if a is not type(None)]
        return parse_value(value, inner[0], path)
    try:
        if typ is bool:
            if isinstance(value, bool):
                return value
            if str(value).lower() in ("true", "1", "yes"):
                return True
            if str(value).lower() in ("false", "0", "no"):
                return False
            raise ValueError
        if typ is int:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError
            return int(str(value)) if isinstance(value, str) else int(value)
        if typ is float:
            return float(value)
        if typ is str:
            return str(value)
        if origin is tuple:
            items = value if isinstance(value, (list, tuple)) else [v for v in str(value).strip("()[] ").split(",") if v.strip()]
            elem = args[0]
            parsed = tuple(parse_value(v.strip() if isinstance(v, str) else v, elem, path) for v in items)
            if Ellipsis not in args and len(parsed) != len(args):
                raise ValueError
            return parsed
    except (TypeError, ValueError):
        pass
    else:
        raise MbabenchError(f"override {path}: unsupported field type {typ}")
    raise MbabenchError(f"override {path}={value!r}: expected {getattr(typ, '__name__', typ)}")


# The largest integer setting without a bound of its own: a count past what an int32 holds is a typo, and past sys.maxsize it
# breaks inside Python's own iteration (islice), after a run's old results were discarded.
MAX_INT = 2**31 - 1


@dataclasses.dataclass(frozen=True)
class Range:
    """The values a numeric setting may take (every element, for a tuple field); None passes where the
    field allows it. Checked when settings are resolved, so that no run starts that could not finish."""

    low: float
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    integer: bool = False
    even: bool = False
    empty: bool = False  # a tuple field may have no entries (an MLP with no hidden layer)

    def check(self, path: str, value: Any) -> None:
        if isinstance(value, tuple) and not value and not self.empty:
            raise MbabenchError(f"{path} needs at least one entry, got none")
        for v in value if isinstance(value, tuple) else (value,):
            if v is None or isinstance(v, (bool, str)):
                continue
            below = v <= self.low if self.low_open else v < self.low
            above = v >= self.high if self.high_open else v > self.high
            what = f"every entry of {path}" if isinstance(value, tuple) else path
            if not math.isfinite(v) or below or above or (self.even and v % 2):
                raise MbabenchError(f"{what} must be {self.describe()}, got {_shown(value)}")
            if self.integer and self.high == math.inf and v > MAX_INT:
                raise MbabenchError(f"{what} must be at most {MAX_INT}, got {_shown(value)}")

    def describe(self) -> str:
        kind = ("an even integer" if self.even else "an integer") if self.integer else "a finite number"
        low, high = _number(self.low), _number(self.high)
        if self.high == math.inf:
            return f"{kind} {'>' if self.low_open else '>='} {low}"
        return f"{kind} in {'(' if self.low_open else '['}{low}, {high}{')' if self.high_open else ']'}"


def _number(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


def _shown(value: Any) -> str:
    return ",".join(str(v) for v in value) if isinstance(value, tuple) else str(value)


COUNT = Range(1, integer=True)          # epochs, episodes, widths, steps: at least one
NON_NEGATIVE_INT = Range(0, integer=True)
POSITIVE = Range(0, low_open=True)      # finite and > 0 (learning rate, eps, EMA warmup constants)
NON_NEGATIVE = Range(0)
FRACTION = Range(0, 1, high_open=True)  # Adam's betas: [0, 1)
SEED = Range(0, MAX_SEED, integer=True)


def check_ranges(obj: Any, ranges: dict[type, dict[str, Range]], prefix: str = "") -> None:
    """Every field of `obj` (and of its nested dataclasses) in the range `ranges` gives its class."""
    rules = ranges.get(type(obj), {})
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            check_ranges(value, ranges, f"{prefix}{f.name}.")
        elif f.name in rules:
            rules[f.name].check(f"{prefix}{f.name}", value)


def apply_tree(obj: Any, tree: dict, ranges: dict[type, dict[str, Range]], prefix: str = "") -> Any:
    """Apply a nested {field: value-or-subtree} to a dataclass with one `replace` per dataclass, so
    fields validated together (dp.image_size and dp.crop_size) can change together."""
    hints = typing.get_type_hints(type(obj))
    names = [f.name for f in dataclasses.fields(obj)]
    changes = {}
    for name, sub in tree.items():
        path = f"{prefix}{name}"
        if name not in names:
            raise MbabenchError(f"override {path}: unknown field {name!r} (choose from {', '.join(names)})")
        current = getattr(obj, name)
        if isinstance(sub, dict):
            if not dataclasses.is_dataclass(current):
                raise MbabenchError(f"override {path}: has no sub-fields")
            changes[name] = apply_tree(current, sub, ranges, f"{path}.")
        elif dataclasses.is_dataclass(current):
            raise MbabenchError(f"override {path}: is a section; set one of its fields ({', '.join(f.name for f in dataclasses.fields(current))})")
        else:
            changes[name] = parse_value(sub, hints[name], path)
            if name in ranges.get(type(obj), {}):  # before the dataclass's own checks divide by it
                ranges[type(obj)][name].check(path, changes[name])
    return dataclasses.replace(obj, **changes)


def override_tree(overrides: dict[str, Any] | None) -> dict:
    """{"a.b": v, "a.c": w} -> {"a": {"b": v, "c": w}}; a path that is also a prefix of another is refused."""
    tree: dict = {}
    for path, value in (overrides or {}).items():
        parts = path.split(".")
        node = tree
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise MbabenchError(f"override {path}: conflicts with the override of {part}")
        if isinstance(node.get(parts[-1]), dict):
            raise MbabenchError(f"override {path}: conflicts with an override of one of its fields")
        node[parts[-1]] = value
    return tree


def dotted(tree: dict, prefix: str = "") -> dict[str, Any]:
    """A nested settings dict as {"training.lr": 1e-4, ...}, the names `--set` takes."""
    out: dict[str, Any] = {}
    for k, v in tree.items():
        out.update(dotted(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out
