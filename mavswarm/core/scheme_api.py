"""The networking-scheme interface and registry (docs/schemes.md).

A scheme decides, each round, who hears whom, which readings reach the decision side, who
gets a new move, and what it all costs in radio transmissions (lost ones included). It is a
`Scheme` subclass, named in a mission's `scheme.kind` by its registered name
(`register_scheme`, or an installed package's entry point in the group `mavswarm.schemes`)
or as "package.module:ClassName"; its own parameters are a frozen
dataclass `Params`, filled and validated from the mission's `scheme.params`. The same class
serves the offline engine (runs >= 1) and the live twin server (runs = 1).
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

if TYPE_CHECKING:
    from mavswarm.core.rng import BatchRng
    from mavswarm.core.schemes import SchemeConfig

_REGISTRY: dict[str, type[Scheme]] = {}
_DOTTED = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*")


@dataclass(frozen=True)
class RoundView:
    """What a scheme sees in round t (1-based): positions (R,N,2), readings (R,N) and who is
    present (R,N) this round; the reports the decision side holds from before (R,N), (R,N,2);
    `memory`: what this scheme returned in `Exchange.memory` last round (None at first)."""

    t: int
    pos_m: np.ndarray
    d_hat_m: np.ndarray
    present: np.ndarray
    report_d_m: np.ndarray
    report_pos_m: np.ndarray
    memory: Any = None


@dataclass(frozen=True)
class Exchange:
    """One round's exchange, all shaped (R, N) unless noted.

    heard_d_m/heard_pos_m (R,N,2): best reading delivered to each agent this round (+inf if
    none) and where it was taken; fresh: agents whose own new reading reached the decision
    side (their reports and personal bests take it); move: agents that receive a new move;
    tx (R,) int: radio transmissions spent (lost ones included); memory: carried to the next
    round's `RoundView.memory` (per-run arrays, so runs stay independent).
    """

    heard_d_m: np.ndarray
    heard_pos_m: np.ndarray
    fresh: np.ndarray
    move: np.ndarray
    tx: np.ndarray
    memory: Any = None

    def checked(self, name: str, R: int, N: int) -> Exchange:
        """This exchange as contiguous float64/bool/int64 arrays of the right shapes."""
        want = {"heard_d_m": ((R, N), np.float64), "heard_pos_m": ((R, N, 2), np.float64),
                "fresh": ((R, N), np.bool_), "move": ((R, N), np.bool_),
                "tx": ((R,), np.int64)}
        out = {}
        for field, (shape, dtype) in want.items():
            a = np.asarray(getattr(self, field))
            if a.shape != shape:
                raise ValueError(f"scheme {name}: Exchange.{field} has shape {a.shape}, "
                                 f"expected {shape}")
            out[field] = np.ascontiguousarray(a, dtype=dtype)
        return Exchange(**out, memory=self.memory)


class Scheme:
    """Base class of a networking scheme; subclasses implement `exchange`.

    `Params`: a frozen dataclass of the scheme's own parameters (None: it takes none); its
    `__post_init__` validates them (raise ValueError naming the field). `__init__` may also
    reject mission-wide settings it does not support (e.g. a per-round budget).
    The scheme may use `config.channel` (loss), `config.budget_per_round`, and the random
    streams of `rng` (draw shapes must not depend on the batch's runs); the total budget
    (`budget_total`) is enforced by the round for every scheme.
    """

    Params: ClassVar[type | None] = None

    def __init__(self, config: SchemeConfig) -> None:
        self.config = config
        self.params = config.params

    def exchange(self, view: RoundView, rng: BatchRng) -> Exchange:
        """Who hears whom in round `view.t`, and its cost."""
        raise NotImplementedError

    @classmethod
    def parse_params(cls, raw: object, where: str = "scheme.params") -> object:
        """`Params` built from a mapping (or an instance of it), validated; names the key."""
        if cls.Params is None:
            if raw not in (None, {}):
                raise ValueError(f"{where}: scheme {cls.__name__} takes no params, got {raw!r}")
            return None
        if isinstance(raw, cls.Params):
            return raw
        from mavswarm.schema import build  # the mission loader's checker: named errors

        return build(cls.Params, raw, where)


def register_scheme(name: str) -> Callable[[type[Scheme]], type[Scheme]]:
    """Class decorator: make a Scheme subclass reachable as `scheme.kind: name`."""

    def deco(cls: type[Scheme]) -> type[Scheme]:
        if not (isinstance(cls, type) and issubclass(cls, Scheme)):
            raise TypeError(f"register_scheme({name!r}) needs a Scheme subclass, got {cls!r}")
        _REGISTRY[name] = cls
        return cls

    return deco


def registered_schemes() -> tuple[str, ...]:
    """Names usable as `scheme.kind`, besides "module:Class"."""
    return tuple(_REGISTRY)


def scheme_class(kind: str) -> type[Scheme]:
    """The Scheme class for a registered name or a "package.module:ClassName" path."""
    cls = _REGISTRY.get(kind) or _from_entry_point(kind)
    if cls is not None:
        return cls
    allowed = f"one of {', '.join(_REGISTRY)} or 'package.module:ClassName'"
    if not isinstance(kind, str) or not _DOTTED.fullmatch(kind):
        raise ValueError(f"scheme.kind must be {allowed}, got {kind!r}")
    module_name, attr = kind.split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"scheme.kind: cannot import {module_name!r} ({exc}); the module "
                         f"must be importable (installed or on PYTHONPATH), got {kind!r}") \
            from None
    cls = getattr(module, attr, None)
    if not (isinstance(cls, type) and issubclass(cls, Scheme)):
        raise ValueError(f"scheme.kind: {attr!r} in {module_name!r} is not a "
                         f"mavswarm Scheme subclass, got {kind!r}")
    return cls


def _from_entry_point(name: object) -> type[Scheme] | None:
    """A scheme an installed package declares under the entry-point group mavswarm.schemes."""
    if not isinstance(name, str) or ":" in name:
        return None
    from importlib.metadata import entry_points

    for ep in entry_points(group="mavswarm.schemes"):
        if ep.name == name:
            cls = ep.load()
            if isinstance(cls, type) and issubclass(cls, Scheme):
                _REGISTRY[name] = cls
                return cls
    return None
