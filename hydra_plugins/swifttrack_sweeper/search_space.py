"""Map the stock Optuna sweeper's parameter grammar onto Optuna distributions.

The grammar is Hydra's own override grammar, parsed by Hydra's ``OverridesParser``:

==============================  ==============================================
``interval(a, b)``              ``FloatDistribution(a, b)``
``int(interval(a, b))``         ``IntDistribution(a, b)`` (both ends included)
``tag(log, interval(a, b))``    ``FloatDistribution(a, b, log=True)``
``choice(a, b, c)`` / ``a,b,c`` ``CategoricalDistribution([a, b, c])``
``range(a, b, step)``           ``IntDistribution`` / ``FloatDistribution`` with ``step``;
                                Hydra's half-open semantics: ``range(1, 4)`` is 1, 2, 3
anything else                   a fixed value, passed through to every job unchanged
==============================  ==============================================
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import ChoiceSweep, IntervalSweep, Override, RangeSweep
from optuna.distributions import (
    BaseDistribution,
    CategoricalDistribution,
    FloatDistribution,
    IntDistribution,
)

_CATEGORICAL_TYPES = (type(None), bool, int, float, str)


class SearchSpaceError(ValueError):
    """A sweep parameter that cannot be mapped onto an Optuna distribution."""


@dataclass
class SearchSpace:
    """The parsed ``params`` of a sweep.

    Attributes:
        distributions: Name -> Optuna distribution, for the swept parameters (asked per trial).
        fixed: Override strings (``key=value``) passed unchanged to every job.
        keys: Name -> override key with its prefix (``+``/``++``) for the swept parameters.
    """

    distributions: dict[str, BaseDistribution] = field(default_factory=dict)
    fixed: list[str] = field(default_factory=list)
    keys: dict[str, str] = field(default_factory=dict)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _interval_to_distribution(name: str, sweep: IntervalSweep) -> BaseDistribution:
    tags = set(sweep.tags)
    unknown = tags - {"log"}
    if unknown:
        raise SearchSpaceError(
            f"Parameter {name!r}: unsupported tag(s) {sorted(unknown)} on interval "
            f"({sweep.start}, {sweep.end}); only 'log' is understood."
        )
    log = "log" in tags
    low, high = sweep.start, sweep.end
    if low is None or high is None or low > high:
        raise SearchSpaceError(
            f"Parameter {name!r}: interval needs start <= end, but got {low=}, {high=}."
        )
    if log and low <= 0:
        raise SearchSpaceError(
            f"Parameter {name!r}: tag(log, interval(...)) needs a start > 0, but got {low=}."
        )
    if _is_int(low) and _is_int(high):
        return IntDistribution(int(low), int(high), log=log)
    return FloatDistribution(float(low), float(high), log=log)


def _range_to_distribution(name: str, sweep: RangeSweep) -> BaseDistribution:
    if sweep.tags:
        raise SearchSpaceError(
            f"Parameter {name!r}: tags {sorted(sweep.tags)} are not supported on range(); "
            "Optuna has no log-scale distribution with a step. Use tag(log, interval(a, b))."
        )
    start, stop, step = sweep.start, sweep.stop, sweep.step
    if start is None or stop is None or step is None or step <= 0 or start >= stop:
        raise SearchSpaceError(
            f"Parameter {name!r}: range needs start < stop and step > 0, "
            f"but got {start=}, {stop=}, {step=}."
        )
    # Hydra's range is half-open (like Python's): the last value is the largest start + k * step
    # strictly below stop.
    n_values = math.ceil((stop - start) / step - 1e-9)
    last = start + (n_values - 1) * step
    if _is_int(start) and _is_int(stop) and _is_int(step):
        return IntDistribution(int(start), int(last), step=int(step))
    return FloatDistribution(float(start), float(last), step=float(step))


def _choice_to_distribution(name: str, sweep: ChoiceSweep) -> BaseDistribution:
    if sweep.tags:
        raise SearchSpaceError(
            f"Parameter {name!r}: tags {sorted(sweep.tags)} are not supported on choice()."
        )
    choices = list(sweep.list)
    if not choices:
        raise SearchSpaceError(f"Parameter {name!r}: choice() needs at least one value.")
    for choice in choices:
        if not isinstance(choice, _CATEGORICAL_TYPES):
            raise SearchSpaceError(
                f"Parameter {name!r}: choice value {choice!r} ({type(choice).__name__}) is not "
                "a None/bool/int/float/str; Optuna categoricals cannot hold lists or dicts."
            )
    return CategoricalDistribution(choices)


def override_to_distribution(override: Override) -> BaseDistribution:
    """Map one parsed sweep override onto an Optuna distribution.

    Args:
        override: A Hydra override for which ``is_sweep_override()`` is true.

    Returns:
        The Optuna distribution.

    Raises:
        SearchSpaceError: If the sweep kind, its tags or its bounds cannot be mapped.
    """
    name = override.get_key_element()
    value = override.value()
    if isinstance(value, IntervalSweep):
        return _interval_to_distribution(name, value)
    if isinstance(value, RangeSweep):
        return _range_to_distribution(name, value)
    if isinstance(value, ChoiceSweep):
        return _choice_to_distribution(name, value)
    raise SearchSpaceError(f"Parameter {name!r}: unsupported sweep {value!r}.")


def _param_to_override_string(name: str, value: Any) -> str:
    if isinstance(value, bool):
        return f"{name}={str(value).lower()}"
    if value is None:
        return f"{name}=null"
    if isinstance(value, (list, tuple)):
        # A YAML list means a categorical, like the plain comma form.
        return f"{name}=" + ",".join(str(v) for v in value)
    return f"{name}={value}"


def parse_search_space(
    params: Mapping[str, Any] | None,
    arguments: list[str] | None = None,
    parser: OverridesParser | None = None,
) -> SearchSpace:
    """Parse the sweeper's ``params`` and the command-line overrides into a search space.

    Args:
        params: ``hydra.sweeper.params``: name -> grammar string (or a plain value).
        arguments: Command-line overrides of the sweep; a swept one (``x=interval(0, 1)``)
            replaces a ``params`` entry of the same name, a plain one is passed through.
        parser: The parser to use (one created with the config loader resolves
            interpolations); a bare one when omitted.

    Returns:
        The distributions to ask per trial and the fixed overrides for every job.

    Raises:
        SearchSpaceError: If an entry cannot be parsed or mapped; the message names it.
    """
    parser = parser or OverridesParser.create()
    strings = [_param_to_override_string(str(k), v) for k, v in (params or {}).items()]
    strings.extend(arguments or [])
    space = SearchSpace()
    fixed: dict[str, str] = {}
    for string in strings:
        try:
            override = parser.parse_override(string)
        except Exception as exc:  # Hydra raises OverrideParseException and friends.
            raise SearchSpaceError(f"Cannot parse sweep parameter {string!r}: {exc}") from exc
        key = override.get_key_element()
        name = key.lstrip("+~")
        if override.is_sweep_override():
            fixed.pop(name, None)
            space.distributions[name] = override_to_distribution(override)
            space.keys[name] = key
        else:
            space.distributions.pop(name, None)
            space.keys.pop(name, None)
            fixed[name] = f"{key}={override.get_value_element_as_str()}"
    space.fixed = list(fixed.values())
    return space


def format_override_value(value: Any) -> str:
    """Format a sampled parameter value as a Hydra override value.

    Args:
        value: A value sampled by Optuna (None, bool, int, float or str).

    Returns:
        The value as the override grammar reads it back: strings are quoted unless they are
        plain identifiers or paths.
    """
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    text = str(value)
    if text and all(c.isalnum() or c in "_-./:@" for c in text) and not text[0].isdigit():
        return text
    escaped = text.replace("\\", "\\\\").replace("'", "\\'")
    return f"'{escaped}'"
