"""Hypothesis strategies for ``tests/test_fuzz.py``: the inputs a user (or a broken sensor, a
corrupted file, a typo on the command line) can hand the public API, each with the facts the
test's oracle needs (``Obs.entries_ok``: whether an observation has the right number of numbers).

Nothing here imports torch, mujoco or the library: the strategies are built from plain numbers
and from what the test passes in (a robot's size, a typical observation, a base checkpoint).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

NAN, INF = float("nan"), float("inf")
BIG = float(np.finfo(np.float64).max)
NON_FINITE = (NAN, INF, -INF)
# Finite values no sensor or reference produces (the "absurd samples", 1e6-1e300 rad)
ABSURD = (1e6, -1e6, 1e12, 1e300, -1e300, BIG, -BIG)
SPECIAL = NON_FINITE + ABSURD + (-0.0, 5e-324, -5e-324)

VALID_FLAGS = (True, True, True, False, 1, 0, np.True_, np.False_)


# ----------------------------------------------------------------------------- observations
@dataclass(frozen=True)
class Obs:
    """One generated observation.

    Attributes:
        value: what is passed to ``act`` (an array of any shape and dtype, a list, junk).
        entries_ok: it holds exactly ``d`` numbers (in any shape): the controller must act on it
            (or treat it as a missing sample), never refuse it.
        flat: the float64 ``(d,)`` vector the controller must use (``entries_ok`` only).
        label: the generator's branch, for the notes of a failing example.
    """

    value: Any
    entries_ok: bool
    flat: np.ndarray | None
    label: str


def _shapes(size: int) -> list[tuple[int, ...]]:
    shapes = [(size,)]
    if size:
        shapes += [(size, 1), (1, size), (1, size, 1)]
        shapes += [(a, size // a) for a in range(2, size) if size % a == 0][:2]
    if size == 1:
        shapes.append(())
    return shapes


def _contain(draw: Any, arr: np.ndarray, shape: tuple[int, ...]) -> Any:
    """``arr`` reshaped, as one of the containers a caller might use."""
    arr = arr.reshape(shape)
    kinds = ["f64", "f64", "f32", "list", "tuple"]
    if np.isfinite(arr).all() and (np.abs(arr) < 1e15).all():
        kinds.append("int")
    kind = draw(st.sampled_from(kinds))
    if kind == "f32":
        with np.errstate(over="ignore"):
            return arr.astype(np.float32)
    if kind == "int":
        return np.round(arr).astype(np.int64)
    if kind == "list":
        return arr.tolist()
    if kind == "tuple":
        return tuple(arr.ravel().tolist()) if arr.ndim else arr.item()
    return arr


def _as_used(value: Any) -> np.ndarray:
    """The float64 ``(d,)`` vector a controller makes of ``value``."""
    with np.errstate(over="ignore"):
        return np.asarray(value, dtype=np.float64).reshape(-1)


@st.composite
def observations(draw: Any, d: int, typical: np.ndarray) -> Obs:
    """An observation for a robot with ``d`` entries near ``typical``: clean, with NaN / inf /
    absurd entries, all absurd, of the wrong size, or not numbers at all."""
    kind = draw(st.sampled_from(["clean"] * 4 + ["special"] * 3 + ["absurd"] * 2 + ["wrong_size", "junk"]))
    noise = hnp.arrays(np.float64, d, elements=st.floats(-0.5, 0.5))
    if kind in ("clean", "special", "absurd"):
        arr = typical + draw(noise)
        if kind == "special":
            mask = np.asarray(draw(st.lists(st.booleans(), min_size=d, max_size=d)))
            mask[draw(st.integers(0, d - 1))] = True
            arr[mask] = draw(st.lists(st.sampled_from(SPECIAL), min_size=d, max_size=d))[: int(mask.sum())]
        elif kind == "absurd":
            sign = np.where(np.asarray(draw(st.lists(st.booleans(), min_size=d, max_size=d))), 1.0, -1.0)
            magnitude = draw(st.lists(st.floats(1e3, 1e300), min_size=d, max_size=d))
            arr = sign * np.asarray(magnitude)
        value = _contain(draw, arr, draw(st.sampled_from(_shapes(d))))
        return Obs(value, True, _as_used(value), kind)
    if kind == "wrong_size":
        size = draw(st.sampled_from(sorted({0, 1, d - 1, d + 1, 2 * d} - {d})))
        arr = draw(hnp.arrays(np.float64, size, elements=st.floats(-3, 3)))
        return Obs(_contain(draw, arr, draw(st.sampled_from(_shapes(size)))), False, None, kind)
    junk = draw(
        st.sampled_from([None, "x", ["x"] * d, [[0.0] * (d - 1), [0.0]], [None] * (d + 1), {"q": 0.0}, object()])
    )
    return Obs(junk, False, None, f"junk {type(junk).__name__}")


# ----------------------------------------------------------------------------- reference windows
@dataclass(frozen=True)
class Field:
    """One generated field of a reference window (``q``, ``qd`` or ``qdd``)."""

    value: Any  # absent when ``present`` is False
    present: bool
    label: str


@st.composite
def corrupt_field(draw: Any, arr: np.ndarray, n: int) -> Field:
    """``arr`` ``(rows, n)`` (a real reference's rows) made unusable, or nearly: fewer rows, another
    column count, 1-D, a NaN / inf or absurd entry, missing, not numbers."""
    kind = draw(st.sampled_from(["short", "columns", "1d", "non_finite", "non_finite", "absurd", "gone", "junk"]))
    if kind == "short":
        return Field(arr[: draw(st.integers(0, max(len(arr) - 1, 0)))].copy(), True, "short")
    if kind == "columns":
        cols = draw(st.sampled_from(sorted({0, 1, n - 1, n + 1} - {n})))
        return Field(np.zeros((len(arr), cols)), True, "columns")
    if kind == "1d":
        return Field(arr[0].copy(), True, "1d")
    if kind in ("non_finite", "absurd"):
        arr = arr.copy()
        r, c = draw(st.integers(0, len(arr) - 1)), draw(st.integers(0, n - 1))
        arr[r, c] = draw(st.sampled_from(NON_FINITE if kind == "non_finite" else ABSURD))
        return Field(arr, True, f"{kind} at row {r}")
    if kind == "gone":
        return Field(None, False, "gone")
    return Field(draw(st.sampled_from(["x", None, [["x"] * n]])), True, "junk")


@st.composite
def window_fields(draw: Any, base: Any, n: int) -> dict[str, Field]:
    """``q``, ``qd``, ``qdd`` from a real window ``base`` (rows of one reference): the first
    ``rows`` of each, with none, one or two of them corrupted (:func:`corrupt_field`)."""
    rows = draw(st.integers(1, len(base.q)))
    fields = {name: Field(np.asarray(getattr(base, name))[:rows].copy(), True, "good") for name in ("q", "qd", "qdd")}
    for name in draw(st.permutations(list(fields)))[: draw(st.sampled_from([0, 0, 1, 1, 1, 2]))]:
        fields[name] = draw(corrupt_field(fields[name].value, n))
    return fields


def make_window(fields: dict[str, Field]) -> SimpleNamespace:
    """The window object (duck-typed, as ``controllers.ReferenceWindow`` allows)."""
    return SimpleNamespace(**{name: f.value for name, f in fields.items() if f.present})


def window_rows_ok(fields: dict[str, Field], rows: int, n: int) -> bool | None:
    """Whether the window's first ``rows`` rows are what a controller reads: every field present,
    numeric ``(>= rows, n)`` and finite there. None: finite but absurd there (a controller may act
    or refuse what its sum of terms makes of it)."""
    absurd = False
    for f in fields.values():
        if not f.present or not isinstance(f.value, np.ndarray):
            return False
        arr = f.value
        if arr.ndim != 2 or arr.shape[1] != n or len(arr) < rows:
            return False
        head = arr[:rows]
        if not np.isfinite(head).all():
            return False
        absurd |= bool((np.abs(head) >= 1e6).any())
    return None if absurd else True


# ----------------------------------------------------------------------------- numbers for configs
def numbers(low: float = -10.0, high: float = 1e6) -> st.SearchStrategy[Any]:
    """A numeric config value: ordinary floats, ints, the special values, numpy scalars."""
    return st.one_of(
        st.floats(low, high),
        st.integers(-3, 1000),
        st.sampled_from([0.0, -0.0, -1.0, 1e-300, 1e300, *NON_FINITE]),
        st.sampled_from([np.float64(0.5), np.float32(2.0), np.int64(3)]),
    )


WRONG_TYPES = ("1", "", None, [1.0], {"a": 1}, b"1", object())


def maybe_wrong_type(strategy: st.SearchStrategy[Any]) -> st.SearchStrategy[Any]:
    """``strategy``, or now and then a value of another type."""
    return st.one_of(strategy, strategy, strategy, st.sampled_from(WRONG_TYPES))


def counts(high: int = 6) -> st.SearchStrategy[Any]:
    """An integer config field (a count): mostly small ints, with 0, negatives, bools, floats,
    numpy ints and NaN."""
    return st.one_of(
        st.integers(1, high),
        st.integers(1, high),
        st.integers(-3, 0),
        st.sampled_from([True, False, 2.0, 2.5, np.int64(2), np.int32(1), NAN, INF]),
    )


def is_real(value: Any) -> bool:
    """A real number (Python or numpy), bools excluded."""
    import numbers as _numbers

    return isinstance(value, _numbers.Real) and not isinstance(value, (bool, np.bool_))


def is_count(value: Any, low: int = 1) -> bool:
    """An integer (Python or numpy, not a bool) ``>= low``."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)) and value >= low


def finite_at_least(value: Any, low: float, strict: bool = False) -> bool:
    return is_real(value) and math.isfinite(value) and (value > low if strict else value >= low)


# ----------------------------------------------------------------------------- checkpoints
PWNED: list[str] = []


def mark_pwned(*args: Any) -> None:
    """What a malicious pickle calls when it is unpickled: the test fails if this ever runs."""
    PWNED.append(repr(args))


class Evil:
    """An object whose unpickling calls :func:`mark_pwned` (a stand-in for ``os.system``)."""

    def __reduce__(self) -> tuple:
        return (mark_pwned, ("unpickled",))


def plain_values(tensor: Any = None) -> st.SearchStrategy[Any]:
    """The values a crafted checkpoint may hold where a config, a weight or a metadata entry is
    expected: plain types, small ints (never sizes that allocate gigabytes), short lists and dicts,
    and (with ``tensor``, a callable ``(values) -> tensor``) small tensors."""
    leaf = st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-3, 48),
        st.floats(allow_nan=True, allow_infinity=True),
        st.text(max_size=6),
        st.sampled_from(["acrkn", "ffnn", "nonlinear", "none", "absolute", "difference"]),
    )
    if tensor is not None:
        leaf = st.one_of(leaf, st.lists(st.floats(-1e3, 1e3), min_size=0, max_size=4).map(tensor))
    return st.recursive(
        leaf,
        lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=3),
        max_leaves=6,
    )


# ----------------------------------------------------------------------------- command line
TYPE_PROBES = (
    "0", "1", "2", "3", "5", "40", "-1", "-5", "1.5", "0.5", "2e-3", "1e3", "nan", "inf", "-inf",
    "x", "", " ", "1,2", "0x10",
)  # fmt: skip


@dataclass(frozen=True)
class Option:
    """One optional argument of a sub-command, from its argparse action."""

    flag: str
    nargs: Any
    valid: tuple[str, ...]  # values its type and choices accept
    invalid: tuple[str, ...]  # values they refuse (a usage error)
    flag_only: bool  # store_true: takes no value


def _accepts(action: argparse.Action, text: str) -> bool:
    try:
        value = action.type(text) if callable(action.type) else text
    except (argparse.ArgumentTypeError, TypeError, ValueError):
        return False
    return action.choices is None or value in action.choices


def options_of(parser: argparse.ArgumentParser, skip: tuple[str, ...] = ()) -> list[Option]:
    """The optional arguments of a sub-command parser (``-h`` and ``skip`` left out), each with
    the probe values its ``type`` / ``choices`` accept and refuse."""
    out = []
    for action in parser._actions:
        if not action.option_strings or isinstance(action, argparse._HelpAction):
            continue
        flag = max(action.option_strings, key=len)
        if flag in skip:
            continue
        if action.nargs == 0:
            out.append(Option(flag, 0, (), (), True))
            continue
        probes = TYPE_PROBES + tuple(str(c) for c in (action.choices or ()))
        valid = tuple(p for p in probes if _accepts(action, p))
        invalid = tuple(p for p in TYPE_PROBES + ("quadrotor", "ILQR") if not _accepts(action, p))
        out.append(Option(flag, action.nargs, valid, invalid, False))
    return out


def _arity(nargs: Any) -> st.SearchStrategy[int]:
    if nargs is None or nargs == "?":
        return st.just(1)
    if isinstance(nargs, int):
        return st.just(nargs)
    return st.integers(1, 3)  # "+" / "*"


@st.composite
def valid_chunk(draw: Any, option: Option) -> list[str]:
    """``[flag, values...]`` that the parser accepts."""
    if option.flag_only:
        return [option.flag]
    n = draw(_arity(option.nargs))
    return [option.flag, *draw(st.lists(st.sampled_from(option.valid), min_size=n, max_size=n))]


@st.composite
def invalid_chunk(draw: Any, options: list[Option]) -> tuple[list[str], str]:
    """A chunk the parser must refuse, with a word its error line names: a refused value, too
    few values, an unknown option, a value for a flag."""
    kinds = ["value"] * 4 + ["arity", "unknown", "flag_value"]
    kind = draw(st.sampled_from(kinds))
    typed = [o for o in options if o.invalid and not o.flag_only]
    if kind == "value" and typed:
        option = draw(st.sampled_from(typed))
        n = draw(_arity(option.nargs))
        values = draw(st.lists(st.sampled_from(option.valid or option.invalid), min_size=n, max_size=n))
        values[draw(st.integers(0, n - 1))] = draw(st.sampled_from(option.invalid))
        return [option.flag, *values], option.flag
    valued = [o for o in options if not o.flag_only]
    if kind == "arity" and valued:
        option = draw(st.sampled_from(valued))
        short = 1 if option.nargs == 2 else 0
        return [
            option.flag,
            *draw(st.lists(st.sampled_from(option.valid), min_size=short, max_size=short)),
        ], option.flag
    flags = [o for o in options if o.flag_only]
    if kind == "flag_value" and flags:
        option = draw(st.sampled_from(flags))
        return [f"{option.flag}=1"], option.flag
    return [draw(st.sampled_from(["--zz-unknown", "--zz-unknown=3"]))], "unrecognized arguments"
