"""One typed config layer: every field of a config dataclass declares its unit, range and help.

A field is declared once, with `setting(default, help, unit=..., lo=..., hi=...)`; from
that one declaration come its default, its check (`check`), its command-line flag
(`add_flags`: ``--xi-x`` for field ``xi_x``) and its reading from JSON (`from_dict`).
Checks run on the host before anything is built or compiled; a refusal is an `InputError`
whose message is one line naming the field, the value and the allowed range.

On the command line every flag of a config field is given at most once: a list flag
takes all its values after one flag (``--seeds 0 1 2``), and a repeated flag
(``--seeds 0 --seeds 1``, or ``--rollouts`` beside ``--total-rollouts``) is refused in one
line, never silently replaced or appended. `refuse_repeats` gives every other flag of the
command line the same rule (``--out``, ``--config``, ``--resume``, render's and bench's flags).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from typing import Any

MAX_LEARNERS = 4096  # most values of a list of ints (seeds: one learner each) and learners of one run
KINDS = ("real", "int", "bool", "str", "ints", "reals", "object")  # what a field holds: a finite number,
# an integer, true/false, a string, a list of distinct integers, a list of `size` finite numbers, an object


class InputError(ValueError):
    """A refused input. `field` names it (None for problems not tied to one field)."""

    def __init__(self, message: str, field: str | None = None):
        super().__init__(message)
        self.field = field


@dataclasses.dataclass(frozen=True)
class Setting:
    """What one config field holds: kind, unit, range or choices, help; `sweep`: a sweep axis."""

    help: str
    kind: str = "real"
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple = ()
    sweep: bool = False
    flag: bool = True  # has a command-line flag
    aliases: tuple = ()  # further flag names, e.g. ("--rollouts",)
    size: int = 0  # kind "reals": how many numbers
    optional: bool = False  # None is allowed (e.g. "search for one")
    words: str = ""  # what the field takes, for --help and refusals, where a rule beyond lo and hi decides it

    def allowed(self) -> str:
        """What the field takes, for a refusal: choices quoted as a config file spells them ('psd' or
        'sym_proj'), ranges as intervals with the unit; a field's own `words` where it has them."""
        if self.words:
            return self.words
        if self.choices:
            return one_of(repr(c) for c in self.choices)
        if self.kind == "bool":
            return "true or false"
        if self.kind == "object":
            return "an object"
        if self.kind == "str":
            return "a string"
        unit = f" {self.unit}" if self.unit else ""
        if self.kind == "real" and self.hi is None and self.lo is not None:
            return f"a finite number {'>' if self.lo_open else '>='} {_num(self.lo)}{unit}"
        lo = "-inf" if self.lo is None else _num(self.lo)
        hi = "inf" if self.hi is None else _num(self.hi)
        what = {"real": "a number", "int": "an int", "reals": "",
                "ints": f"a non-empty list of at most {MAX_LEARNERS} distinct ints"}[self.kind]
        if self.kind == "ints":
            return f"{what} in [{lo}, {hi}]"
        if self.kind == "reals":
            span = f" in [{lo}, {hi}]" if self.lo is not None or self.hi is not None else ""
            return f"{self.size} finite numbers{span}{unit}" + (" or none" if self.optional else "")
        none = " or none" if self.optional else ""
        return f"{what} in {'(' if self.lo_open else '['}{lo}, {hi}{')' if self.hi_open else ']'}{unit}{none}"

    def plain(self, unit: bool = True) -> str:
        """What the field takes, in words for --help ("psd or sym_proj", "0 to 1 m", "an integer from 2 to 10");
        without `unit` the unit is left out (a default beside it shows it)."""
        if self.words:
            return self.words
        if self.choices:
            return one_of(self.choices)
        if self.kind in ("bool", "object", "str"):
            return self.allowed()
        unit = f" {self.unit}" if self.unit and unit else ""
        if self.kind == "reals":
            span = "" if self.lo is None or self.hi is None else f" from {_num(self.lo)} to {_num(self.hi)}"
            return f"{self.size} numbers{span}" + (f", in {self.unit}" if self.unit else "")
        lo = None if self.lo is None else _num(self.lo)
        hi = None if self.hi is None else _num(self.hi)
        if lo is not None and hi is not None and not (self.lo_open or self.hi_open):
            span = f"{lo} to {hi}{unit}"
        elif lo is not None and hi is None and not self.lo_open:
            span = f"{lo} or more{unit}"
        else:
            parts = ([] if lo is None else [f"{'more than' if self.lo_open else 'at least'} {lo}"]) + \
                    ([] if hi is None else [f"{'less than' if self.hi_open else 'at most'} {hi}"])
            span = " and ".join(parts) + unit if parts else "any finite number" + unit
        if self.kind in ("int", "ints"):
            span = f"from {span}" if " to " in span else span
        if self.kind == "int":
            return f"an integer {span}"
        if self.kind == "ints":
            return f"up to {MAX_LEARNERS} different integers {span}"
        return span + (", or none" if self.optional else "")

    def ok(self, v) -> bool:
        if v is None and self.optional:
            return True
        if self.kind == "reals":  # each number in range where one is given
            return isinstance(v, (list, tuple)) and len(v) == self.size and all(self._in(x, is_real) for x in v)
        if self.choices:
            return isinstance(v, str) and v in self.choices
        if self.kind == "bool":
            return isinstance(v, bool)
        if self.kind == "str":
            return isinstance(v, str)
        if self.kind == "object":
            return isinstance(v, dict)
        if self.kind == "ints":
            return (isinstance(v, (list, tuple)) and 0 < len(v) <= MAX_LEARNERS
                    and all(self._in(s, is_int) for s in v) and len(set(v)) == len(v))
        return self._in(v, is_int if self.kind == "int" else is_real)

    def _in(self, v, typed) -> bool:
        if not typed(v):
            return False
        above = self.lo is None or (v > self.lo if self.lo_open else v >= self.lo)
        return above and (self.hi is None or (v < self.hi if self.hi_open else v <= self.hi))


def setting(default: Any, help: str, **kw) -> Any:
    """A dataclass field with its `Setting` (a list or dict default is copied per instance)."""
    if kw.get("choices"):
        kw.setdefault("kind", "str")
    meta = {"setting": Setting(help, **kw)}
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def settings(cls) -> dict[str, Setting]:
    """name -> Setting of every declared field of a config class (or instance)."""
    return {f.name: f.metadata["setting"] for f in dataclasses.fields(cls) if "setting" in f.metadata}


def is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def is_real(v) -> bool:
    """A finite int or float (bools are not numbers here; NaN and inf are refused)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def short_repr(v, limit: int = 80) -> str:
    """repr of a value as the user wrote it (tuples as lists), cut to `limit` characters."""
    r = repr(list(v) if isinstance(v, tuple) else v)
    return r if len(r) <= limit else r[:limit - 3] + "..."


def refuse(name: str, value, allowed: str, prefix: str = "") -> None:
    """Raises the one-line `InputError`: ``{prefix}{name} = value is out of range; allowed: ...``."""
    raise InputError(f"{prefix}{name} = {short_repr(value)} is out of range; allowed: {allowed}", field=name)


def check(cfg, prefix: str = "") -> None:
    """Checks every declared field of `cfg` against its `Setting`, in declaration order."""
    for name, s in settings(cfg).items():
        v = getattr(cfg, name)
        if not s.ok(v):
            refuse(name, v, s.allowed(), prefix)


def check_replaced(cls, items, prefix: str = "") -> None:
    """Checks config-file values that flags replace, as if no flag had: `items` are (label, field, value)
    of `cls`'s fields; a bad one is refused in one line (`refuse`) saying the file's value is checked too."""
    specs = settings(cls)
    for label, k, v in items:
        s = specs[k]
        if not s.ok(tuple(v) if isinstance(v, list) and s.kind in ("ints", "reals") else v):
            refuse(label, v, s.allowed() + " (the flag replaces it, but the file's value is checked too)", prefix)


def from_dict(cls, d, what: str):
    """`cls(**d)` for a JSON object `d` of `cls`'s fields; a non-object or unknown keys are refused.

    Lists become tuples where the field's default is a tuple. Values are checked by `check`.
    """
    if not isinstance(d, dict):
        raise InputError(f"the config is {json_kind(d)}; allowed: an object of {what}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(fields), key=str)
    if unknown:
        raise InputError(f"unknown key(s) {unknown}; allowed: {sorted(fields)}")
    d = {k: tuple(v) if isinstance(v, list) and isinstance(fields[k].default, tuple) else v
         for k, v in d.items()}
    return cls(**d)


def json_kind(v) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(v), "a number")


def flag_name(name: str) -> str:
    return "--" + name.replace("_", "-")


def one_of(choices) -> str:
    """Choices in words: "a", "a or b", "a, b or c"."""
    c = [str(x) for x in choices]
    return c[0] if len(c) == 1 else ", ".join(c[:-1]) + " or " + c[-1]


def flag_help(s: Setting, default) -> str:
    """A flag's help: the field's help, its default and, unless the help names every choice, what it takes."""
    if isinstance(default, bool):
        shown = str(default).lower()
    elif isinstance(default, (tuple, list)):
        shown = " ".join(_num(v) for v in default)
    elif isinstance(default, (int, float)):
        shown = _num(default) + (f" {s.unit}" if s.unit else "")
    elif default is None:  # the help says what happens without the flag
        return f"{s.help} ({s.plain()})"
    else:
        shown = str(default)
    if s.kind == "bool" or (s.choices and all(str(c) in s.help for c in s.choices)):
        return f"{s.help} (default {shown})"  # the flag's choices or the help name what it takes
    return f"{s.help} (default {shown}; {s.plain(unit=not isinstance(default, (int, float)))})"


def _num(v) -> str:
    if isinstance(v, float) and v.is_integer() and abs(v) < 1e16:
        return str(int(v))  # 1000000, not 1e+06
    return f"{v:g}" if isinstance(v, float) else str(v)


def _bool(text: str) -> bool:
    t = text.lower()
    if t in ("true", "1", "yes", "on"):
        return True
    if t in ("false", "0", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"{text!r} is not true or false")


class Once(argparse.Action):
    """Stores a flag's value; a second occurrence of the flag (or of an alias) is refused."""

    def __call__(self, parser, namespace, values, option_string=None):
        if getattr(namespace, self.dest, None) is not None:
            names = " / ".join(self.option_strings)
            raise argparse.ArgumentError(self, f"given twice; give {names} once"
                                         + (" with all its values" if self.nargs not in (None, "?") else ""))
        setattr(namespace, self.dest, values)


_GIVEN = "_flags_given"  # namespace attribute: the flags `refuse_repeats` saw in one parse


def refuse_repeats(parser: argparse.ArgumentParser) -> None:
    """Makes every optional flag of `parser` and of its subcommands refuse a second occurrence, as `Once`
    does for the config fields: a repeated --out, --config, --resume or --seed never silently wins.

    Flags that collect several occurrences on purpose (action "append", e.g. sweep's --base) and help
    are left as they are. The parse's record of the flags seen is removed from the namespace once the
    parse ends (`strip_given`).
    """
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):
                refuse_repeats(sub)
            continue
        if (not action.option_strings or isinstance(action, (Once, argparse._HelpAction, argparse._AppendAction,
                                                              argparse._VersionAction))
                or getattr(type(action), "_refuses_repeats", False)):
            continue
        action.__class__ = type(f"Once{type(action).__name__}", (type(action),),
                                {"__call__": _once_call, "_refuses_repeats": True})


def _once_call(self, parser, namespace, values, option_string=None):
    seen = getattr(namespace, _GIVEN, None)
    if seen is None:
        seen = set()
        setattr(namespace, _GIVEN, seen)
    if self.dest in seen:
        names = " / ".join(self.option_strings)
        raise argparse.ArgumentError(self, f"given twice; give {names} once")
    seen.add(self.dest)
    super(type(self), self).__call__(parser, namespace, values, option_string)


def strip_given(namespace: argparse.Namespace) -> argparse.Namespace:
    """The namespace without `refuse_repeats`'s record."""
    if hasattr(namespace, _GIVEN):
        delattr(namespace, _GIVEN)
    return namespace


def add_flags(parser: argparse.ArgumentParser, cls, axes: bool = False, skip=(), dest_prefix: str = "") -> None:
    """One flag per declared field of `cls` (``--xi-x`` for ``xi_x``), default None (not given).

    With `axes`, fields whose `Setting.sweep` is set take one or more values (a sweep axis).
    `dest_prefix` keeps the flags of a nested config apart in the namespace (`given`).
    Each flag may be given once (`Once`): ``--seeds 0 1`` and not ``--seeds 0 --seeds 1``.
    """
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    for name, s in settings(cls).items():
        if not s.flag or name in skip:
            continue
        typ = str if s.choices else {"real": float, "int": int, "ints": int, "reals": float, "bool": _bool}.get(s.kind, str)
        many = s.kind == "ints" or (axes and s.sweep)
        nargs = s.size if s.kind == "reals" else "+" if many else None
        text = flag_help(s, defaults[name])
        if axes and s.sweep:
            text += "; give one or more values to sweep over"
        metavar = None if s.choices else "{true,false}" if s.kind == "bool" else "V"
        parser.add_argument(flag_name(name), *s.aliases, action=Once, dest=dest_prefix + name, type=typ, nargs=nargs,
                            choices=list(s.choices) or None, metavar=metavar, help=text)


def given(args: argparse.Namespace, cls, dest_prefix: str = "") -> dict:
    """The fields of `cls` that flags set (those left None were not given)."""
    out = {}
    for name in settings(cls):
        v = getattr(args, dest_prefix + name, None)
        if v is not None:
            out[name] = tuple(v) if isinstance(v, list) and settings(cls)[name].kind in ("ints", "reals") else v
    return out
