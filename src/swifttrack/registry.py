"""One way from a config option to an object: a registry per config group.

Every group whose options build an object (``loss``, ``balancer``, ``backbone``, ``model``,
``estimator``) keeps a :class:`Registry`. The option's file, its command-line value and its
registry key are one word: ``conf/loss/essential.yaml`` <-> ``loss=essential`` <->
``LOSSES.build("essential", ...)``. A group's config node holds ``name`` and the settings;
:meth:`Registry.from_config` passes the settings to the constructor as keyword arguments.

The defaults live in ``conf/<group>/<name>.yaml`` only: a constructor's settings are required
arguments, and :meth:`Registry.build` names a missing or unknown one instead of a
``TypeError``. A value is checked once, where it is used: the constructor raises
:class:`SettingError` (``loss.theta must be in [0, 1], got 2``), which
:meth:`Registry.from_config` reports as the config key (``config key 'loss.theta' must be
a number in [0, 1], got 2``).
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping
from typing import Any, Generic, TypeVar

T = TypeVar("T", bound=Callable[..., Any])


class SettingError(ValueError):
    """An impossible setting, naming its config key, what was expected and what it got.

    Args:
        key: the config key, ``<group>.<setting>`` (``loss.theta``).
        expected: the accepted range (``in [0, 1]``, ``>= 0``).
        value: the value it got.
        kind: what the value must be besides (``a number``), said in :meth:`config_message`.
    """

    def __init__(self, key: str, expected: str, value: Any, kind: str = "a number") -> None:
        self.key, self.expected, self.value, self.kind = key, expected, value, kind
        super().__init__(f"{key} must be {expected}, got {_show(value)}")

    def config_message(self) -> str:
        """``config key '<key>' must be <kind> <expected>, got <value>``."""
        what = f"{self.kind} {self.expected}" if self.kind else self.expected
        return f"config key '{self.key}' must be {what}, got {self.value!r}"


def _show(value: Any) -> str:
    return f"{value:g}" if _is_number(value) else repr(value)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def check_number(key: str, value: Any, low: float = 0.0, high: float = math.inf) -> float:
    """``value`` as a float, if it is a finite number in ``[low, high]``.

    Raises:
        SettingError: naming ``key``, the range and the bad value.
    """
    expected = f">= {low:g}" if math.isinf(high) else f"in [{low:g}, {high:g}]"
    if not (_is_number(value) and math.isfinite(value) and low <= value <= high):
        raise SettingError(key, expected, value)
    return float(value)


def check_positive(key: str, value: Any) -> float:
    """``value`` as a float, if it is a finite number > 0.

    Raises:
        SettingError: naming ``key`` and the bad value.
    """
    if not (_is_number(value) and math.isfinite(value) and value > 0):
        raise SettingError(key, "> 0", value)
    return float(value)


class Registry(Generic[T]):
    """The constructors of one config group, keyed by option name (detectron2-like).

    Args:
        group: the config group (``loss``), named in every message.
    """

    def __init__(self, group: str) -> None:
        self.group = group
        self._entries: dict[str, T] = {}

    def register(self, name: str, **traits: Any) -> Callable[[T], T]:
        """Decorator adding a constructor (a class or a function) under ``name``.

        Args:
            name: the option name (= config file = command-line value).
            **traits: what the project knows of the option besides how to build it
                (``title="FlowNet Simple"``), set as attributes of the constructor and read
                with :meth:`trait`, so that no list keyed by option names lives elsewhere.

        Raises:
            ValueError: ``name`` is already registered.
        """

        def deco(fn: T) -> T:
            if name in self._entries:
                raise ValueError(f"{self.group} {name!r} is already registered")
            for key, value in traits.items():
                setattr(fn, key, value)
            self._entries[name] = fn
            return fn

        return deco

    def trait(self, name: str, key: str, default: Any = None) -> Any:
        """Trait ``key`` of option ``name`` (see :meth:`register`), ``default`` if unset.

        Raises:
            ValueError: unknown ``name``; the message lists the registered ones.
        """
        return getattr(self[name], key, default)

    def title(self, name: str) -> str:
        """The option's name as tables print it (its ``title`` trait, else ``name``)."""
        return str(self.trait(name, "title", name))

    def names(self) -> list[str]:
        """The registered option names, sorted."""
        return sorted(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __getitem__(self, name: str) -> T:
        """The constructor of ``name``.

        Raises:
            ValueError: unknown ``name``; the message lists the registered ones.
        """
        if name not in self._entries:
            raise ValueError(f"{self.group} name must be one of {self.names()}, got {name!r}")
        return self._entries[name]

    def build(self, name: str, /, *inputs: Any, **settings: Any) -> Any:
        """``<constructor of name>(*inputs, **settings)``, its settings checked first.

        Args:
            name: the option name.
            *inputs: what the caller supplies (``n_tasks`` of a balancer, the scene of an
                estimator), bound to the constructor's first parameters.
            **settings: the option's settings (the config node less ``name``).

        Raises:
            ValueError: unknown ``name``, or settings missing or unknown (naming the config
                file that holds the defaults); a constructor's own check of a value.
        """
        fn = self[name]
        self._check_settings(name, fn, len(inputs), settings)
        return fn(*inputs, **settings)

    def from_config(self, node: Mapping[str, Any], /, *inputs: Any, **extra: Any) -> Any:
        """Build the option a config node names (``cfg.loss``), reporting an impossible
        value by its config key.

        Args:
            node: the group's node: ``name`` and the settings.
            *inputs: as :meth:`build`.
            **extra: settings the caller supplies besides the node's (a backbone name).

        Raises:
            ValueError: as :meth:`build`; a :class:`SettingError` as its
                :meth:`~SettingError.config_message`.
        """
        settings = {str(k): v for k, v in _plain(node).items() if k != "name"}
        try:
            return self.build(str(node["name"]), *inputs, **settings, **extra)
        except SettingError as err:
            raise ValueError(err.config_message()) from err

    def _check_settings(
        self, name: str, fn: Callable[..., Any], n_inputs: int, settings: Mapping[str, Any]
    ) -> None:
        params = list(inspect.signature(fn).parameters.values())
        if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params):
            return  # takes any setting (a backbone's options)
        known = [
            p
            for p in params[n_inputs:]
            if p.kind not in (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.POSITIONAL_ONLY)
        ]
        required = [p.name for p in known if p.default is inspect.Parameter.empty]
        missing = [k for k in required if k not in settings]
        unknown = sorted(set(settings) - {p.name for p in known})
        if missing or unknown:
            raise ValueError(
                f"{self.group} {name!r}: missing settings {missing}, unknown settings {unknown} "
                f"(takes {[p.name for p in known]}; conf/{self.group}/{name}.yaml holds the "
                "defaults)"
            )


def _plain(node: Mapping[str, Any]) -> dict[str, Any]:
    """A config node as a plain dict (an OmegaConf node resolved)."""
    try:
        from omegaconf import DictConfig, OmegaConf
    except ImportError:  # pragma: no cover - omegaconf is a dependency
        return dict(node)
    if isinstance(node, DictConfig):
        return OmegaConf.to_container(node, resolve=True)  # type: ignore[return-value]
    return dict(node)
