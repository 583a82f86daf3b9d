"""Designs of experiments, each built by the library that does it (pydoe, SALib).

A design turns the factors' levels (or bounds) into a table of points, one row a point, one
column a factor, holding the factor values themselves. Every builder takes the factors, the study
seed and its own options as keyword arguments; the options a study file may give a design are
read off the builder's signature, so there is one place that says what each design accepts.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pydoe
from SALib.sample import morris as salib_morris
from SALib.sample import sobol as salib_sobol

from solver.inputs import closest, did_you_mean


class DesignError(ValueError):
    """A design that cannot take the factors or options given; ``field`` names the culprit."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class FactorSpace:
    """What a design needs to know about one factor."""

    name: str
    levels: tuple[float, ...] | None  # None when the study gives bounds only
    bounds: tuple[float, float]  # the given bounds, or the levels' range
    base: float  # the base scene's value (the centre of one-at-a-time sweeps)


@dataclass(frozen=True)
class Design:
    """The design's points, and for one-at-a-time designs the factor each point sweeps."""

    values: np.ndarray  # (points, factors), factor values
    sweep: tuple[str, ...] | None = None


def _levels(factors: Sequence[FactorSpace], design: str) -> list[tuple[float, ...]]:
    for f in factors:
        if f.levels is None:
            raise DesignError(f"factors.{f.name}.levels", f"design {design!r} needs levels")
    return [f.levels for f in factors]


def _at_levels(levels: list[tuple[float, ...]], index: np.ndarray) -> np.ndarray:
    """Level indices (points, factors) -> factor values."""
    index = np.asarray(index).astype(int)
    return np.column_stack([np.asarray(lv, float)[index[:, j]] for j, lv in enumerate(levels)])


def _salib_problem(factors: Sequence[FactorSpace]) -> dict:
    return {
        "num_vars": len(factors),
        "names": [f.name for f in factors],
        "bounds": [list(f.bounds) for f in factors],
    }


def _fit_columns(array: np.ndarray, counts: list[int]) -> list[int] | None:
    """Columns of an orthogonal array holding the factors' level counts, or None."""
    free = list(range(array.shape[1]))
    column_levels = array.max(axis=0) + 1
    chosen = []
    for count in counts:
        match = next((c for c in free if column_levels[c] == count), None)
        if match is None:
            return None
        free.remove(match)
        chosen.append(match)
    return chosen


def orthogonal_array(
    factors: Sequence[FactorSpace], seed: int, *, array: str | None = None
) -> Design:
    """A Taguchi orthogonal array from pydoe's tables (e.g. L25(5^6) for Table 2's 5 x 5 levels).

    Without ``array``, the smallest array with a column for each factor's number of levels.
    """
    levels = _levels(factors, "orthogonal_array")
    counts = [len(lv) for lv in levels]
    names = [array] if array is not None else pydoe.list_orthogonal_arrays()
    for name in names:
        try:
            table = np.asarray(pydoe.get_orthogonal_array(name))
        except ValueError as error:
            raise DesignError("array", str(error)) from None
        columns = _fit_columns(table, counts)
        if columns is not None:
            return Design(_at_levels(levels, table[:, columns]))
    where = f"array {array!r}" if array else "no orthogonal array in pydoe"
    raise DesignError(
        "array" if array else "type",
        f"{where} has columns for {len(counts)} factors with {counts} levels; "
        f"available: {', '.join(pydoe.list_orthogonal_arrays())}",
    )


def fractional_factorial(factors: Sequence[FactorSpace], seed: int, *, reduction: int) -> Design:
    """pydoe's generalised subset design: about 1/reduction of the full factorial, balanced."""
    levels = _levels(factors, "fractional_factorial")
    if isinstance(reduction, bool) or not isinstance(reduction, int) or reduction < 2:
        raise DesignError("reduction", f"must be an integer >= 2, got {reduction!r}")
    try:
        index = pydoe.gsd([len(lv) for lv in levels], reduction)
    except ValueError as error:
        raise DesignError("reduction", f"{error} (got {reduction})") from None
    return Design(_at_levels(levels, index))


def full_factorial(factors: Sequence[FactorSpace], seed: int) -> Design:
    """Every combination of levels (pydoe's fullfact); the first factor varies fastest."""
    levels = _levels(factors, "full_factorial")
    return Design(_at_levels(levels, pydoe.fullfact([len(lv) for lv in levels])))


def two_level(
    factors: Sequence[FactorSpace], seed: int, *, resolution: int | None = None
) -> Design:
    """A regular 2^(k-p) design at each factor's extreme levels (or bounds).

    pydoe's fracfact_by_res at the given resolution; the full 2^k (ff2n) without one.
    """
    k = len(factors)
    if k < 2:
        raise DesignError("factors", f"design 'two_level' needs at least 2 factors, got {k}")
    if resolution is None:
        coded = pydoe.ff2n(k)
    else:
        try:
            coded = pydoe.fracfact_by_res(k, resolution)
        except (ValueError, TypeError) as error:
            raise DesignError("resolution", f"{error} (got {resolution!r})") from None
    low = np.array([f.bounds[0] for f in factors])
    high = np.array([f.bounds[1] for f in factors])
    return Design(np.where(np.asarray(coded) > 0, high, low))


def one_at_a_time(factors: Sequence[FactorSpace], seed: int) -> Design:
    """Each factor swept over its levels, the others at the base scene (the paper's Figs. 6-10)."""
    levels = _levels(factors, "one_at_a_time")
    for f in factors:
        if not np.isfinite(f.base):
            raise DesignError(f"factors.{f.name}", "the base scene sets no value to sweep around")
    base = np.array([f.base for f in factors])
    rows, sweep = [], []
    for j, f in enumerate(factors):
        for value in levels[j]:
            row = base.copy()
            row[j] = value
            rows.append(row)
            sweep.append(f.name)
    return Design(np.array(rows), tuple(sweep))


def _power_of_two(n: int, design: str) -> None:
    if isinstance(n, bool) or not isinstance(n, int) or n < 1 or n & (n - 1):
        raise DesignError("N", f"design {design!r} needs N a power of 2 (e.g. 64), got {n!r}")


def sobol(
    factors: Sequence[FactorSpace], seed: int, *, N: int, calc_second_order: bool = True
) -> Design:
    """SALib's Saltelli-Sobol sample over the bounds: N (k + 2) or N (2k + 2) points."""
    _power_of_two(N, "sobol")
    if len(factors) < 2:
        raise DesignError("factors", "design 'sobol' needs at least 2 factors")
    sample = salib_sobol.sample(
        _salib_problem(factors), N, calc_second_order=bool(calc_second_order), seed=seed
    )
    return Design(np.asarray(sample, float))


def morris(
    factors: Sequence[FactorSpace],
    seed: int,
    *,
    N: int,
    num_levels: int = 4,
    optimal_trajectories: int | None = None,
) -> Design:
    """SALib's Morris trajectories over the bounds: N (k + 1) points."""
    if isinstance(N, bool) or not isinstance(N, int) or N < 2:
        raise DesignError("N", f"design 'morris' needs N >= 2 trajectories, got {N!r}")
    if isinstance(num_levels, bool) or not isinstance(num_levels, int) or num_levels < 2:
        raise DesignError("num_levels", f"must be an integer >= 2, got {num_levels!r}")
    try:
        sample = salib_morris.sample(
            _salib_problem(factors),
            N,
            num_levels=num_levels,
            optimal_trajectories=optimal_trajectories,
            seed=seed,
        )
    except ValueError as error:
        raise DesignError("optimal_trajectories", str(error)) from None
    return Design(np.asarray(sample, float))


DESIGNS: dict[str, Callable[..., Design]] = {
    "orthogonal_array": orthogonal_array,
    "fractional_factorial": fractional_factorial,
    "full_factorial": full_factorial,
    "two_level": two_level,
    "one_at_a_time": one_at_a_time,
    "sobol": sobol,
    "morris": morris,
}

# Designs that sample the bounds rather than take the levels.
SAMPLING = frozenset({"sobol", "morris"})


def design_options(design: str) -> dict[str, object]:
    """The options a design accepts, with their defaults (``inspect.Parameter.empty``: required)."""
    parameters = inspect.signature(DESIGNS[design]).parameters.values()
    return {p.name: p.default for p in parameters if p.kind is p.KEYWORD_ONLY}


def build_design(
    design: str, factors: Sequence[FactorSpace], seed: int, options: dict | None = None
) -> Design:
    """The design's points for these factors; ``DesignError`` names a bad option or factor."""
    if design not in DESIGNS:
        hint = did_you_mean(closest(str(design), DESIGNS))
        raise DesignError("type", f"unknown design {design!r}{hint} (one of {', '.join(DESIGNS)})")
    options = dict(options or {})
    allowed = design_options(design)
    for name in options:
        if name not in allowed:
            known = ", ".join(allowed) or "none"
            hint = did_you_mean(closest(str(name), allowed))
            raise DesignError(name, f"unknown option of design {design!r}{hint} (options: {known})")
    for name, default in allowed.items():
        if default is inspect.Parameter.empty and name not in options:
            raise DesignError(name, f"design {design!r} needs option {name!r}")
    if not factors:
        raise DesignError("factors", "a study needs at least one factor")
    return DESIGNS[design](factors, seed, **options)
