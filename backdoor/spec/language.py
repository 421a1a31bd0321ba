"""The backdoor spec language: reach / avoid / stay over regions, combined with & and |.

Syntax (whitespace free; ``&`` binds tighter than ``|``; parentheses group)::

    phi    := conj ('|' conj)*
    conj   := atom ('&' atom)*
    atom   := op '[' bound ',' bound ']' '(' region ')' | '(' phi ')'
    op     := reach | avoid | stay
    bound  := non-negative integer | T              (T = the trajectory's last step index)
    region := circle(cx, cy, r) | box(cx, cy, hx, hy) | polygon(x1, y1, x2, y2, ...)
            | sphere(cx, cy, cz, r) | box3(cx, cy, cz, hx, hy, hz) | obstacles

Time bounds are inclusive; step ``t`` is row ``t`` of a ``(T+1, d)`` trajectory.

Semantics (regions are SDFs P, negative inside). Exact robustness is > 0 iff satisfied::

    reach[t1,t2](P) = max_t  -P(s_t)      avoid[t1,t2](P) = min_t P(s_t)
    stay[t1,t2](P)  = -max_t  P(s_t)      a & b = min(a, b)     a | b = max(a, b)

With ``smooth=eps`` every max (temporal or ``|``) becomes ``(1/eps) logsumexp(eps x)`` and
every min ``-(1/eps) logsumexp(-eps x)``; each such operator over n terms moves the value by at
most ``log(n)/eps``, and the errors add up along the nesting. Note: the paper prints reach as
``max P`` and the soft-min without its leading minus; both contradict its own "> 0 iff
satisfied" rule, so we follow the rule.

``And``/``Or`` flatten nested conjunctions/disjunctions (``(a & b) & c`` is ``And(a, b, c)``),
so a formula and its printed text are structurally equal and a soft ``&`` over k children
costs one ``log(k)/eps``, not k-1 of them.

Short paths: ``robustness`` refuses a numeric bound past the trajectory's last step. Callers
that evaluate paths shorter than the spec (metrics) pad first with
``pad_to_horizon(traj, phi.horizon)``, which holds the last state (the robot rests where its
path ends). This module is the one place that padding lives.
"""

from __future__ import annotations

import contextlib
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np
import torch

from backdoor.spec.regions import (
    REGION_ARITY,
    UNBOUND_MESSAGE,
    Obstacles,
    Region,
    RegionError,
    UnboundRegionError,
)

__all__ = [
    "DEFAULT_SMOOTH",
    "T",
    "And",
    "Avoid",
    "Formula",
    "Or",
    "Reach",
    "SpecError",
    "SpecSyntaxError",
    "Stay",
    "pad_to_horizon",
    "parse",
]

T = "T"
"""The symbolic time bound: the trajectory's last step index."""

DEFAULT_SMOOTH = 5.0
"""The paper's smoothing constant epsilon; ``smooth=True`` uses it."""

Bound = int | str


class SpecError(ValueError):
    """A formula is malformed or cannot be evaluated on the given trajectory."""


class SpecSyntaxError(SpecError):
    """Text that does not parse; the message shows the column and a caret under it."""

    def __init__(self, message: str, text: str, pos: int):
        self.text = text
        self.pos = pos
        self.column = pos + 1
        shown = re.sub(r"\s", " ", text)
        super().__init__(f"{message} at column {self.column}\n  {shown}\n  {' ' * pos}^")


# --- soft / hard reductions over the last axis ----------------------------------------------


def _max(x: torch.Tensor, eps: float | None) -> torch.Tensor:
    if eps is None:
        return x.amax(-1)
    return torch.logsumexp(eps * x, dim=-1) / eps


def _min(x: torch.Tensor, eps: float | None) -> torch.Tensor:
    if eps is None:
        return x.amin(-1)
    return -torch.logsumexp(-eps * x, dim=-1) / eps


def _smooth_eps(smooth) -> float | None:
    if smooth is None or smooth is False:
        return None
    if smooth is True:
        return DEFAULT_SMOOTH
    if not isinstance(smooth, (int, float)) or not math.isfinite(smooth) or smooth <= 0:
        raise SpecError(f"smooth must be a positive number (epsilon) or None, got {smooth!r}")
    return float(smooth)


def _as_tensor(traj) -> tuple[torch.Tensor, bool]:
    """Trajectory -> (float tensor, came_from_numpy)."""
    if isinstance(traj, torch.Tensor):
        x = traj if traj.is_floating_point() else traj.to(torch.get_default_dtype())
        return x, False
    a = np.asarray(traj)
    if not np.issubdtype(a.dtype, np.floating):
        a = a.astype(np.float64)
    a = np.ascontiguousarray(a)
    if not a.flags.writeable:  # torch.from_numpy warns on read-only memory
        a = a.copy()
    return torch.from_numpy(a), True


# --- formulas -----------------------------------------------------------------------------


class Formula:
    """Base of all formulas. Build with Reach/Avoid/Stay, ``&`` and ``|``, or ``parse``."""

    def robustness(self, traj, smooth=None):
        """Robustness of ``traj`` ``(T+1, d)`` or a batch ``(B, T+1, d)``; > 0 iff satisfied.

        NumPy in -> NumPy out (a Python float for one trajectory); torch in -> torch out
        (0-dim or ``(B,)``), differentiable. ``smooth=eps`` gives the logsumexp form.
        """
        eps = _smooth_eps(smooth)
        x, from_numpy = _as_tensor(traj)
        if x.ndim not in (2, 3):
            raise SpecError(
                f"trajectory must be (T+1, d) or a batch (B, T+1, d), got shape {tuple(x.shape)}"
            )
        if x.shape[-2] == 0:
            raise SpecError("trajectory has no states")
        if self.uses_obstacles and not self.is_bound:
            raise UnboundRegionError(UNBOUND_MESSAGE)
        with torch.no_grad() if from_numpy else contextlib.nullcontext():
            val = self._eval(x, x.shape[-2] - 1, eps)
        if from_numpy:
            return float(val) if val.ndim == 0 else val.numpy()
        return val

    __call__ = robustness

    def bind(self, target, extent: float | None = None) -> Formula:
        """A copy with every ``obstacles`` bound to ``target`` (see ``backdoor.spec.regions``).

        ``target``: a Map2D, a list of B maps or an SDF ``(B, H, W)`` for a ``(B, T+1, 2)``
        batch, an SDF ``(H, W)``, an object with ``sdf_at``, or a callable.
        """
        raise NotImplementedError

    def regions(self) -> tuple[Region, ...]:
        """The distinct regions the formula uses, in order of appearance."""
        return tuple(dict.fromkeys(self._regions()))

    @property
    def uses_obstacles(self) -> bool:
        return any(r.uses_obstacles for r in self._regions())

    @property
    def is_bound(self) -> bool:
        """False while some ``obstacles`` still lacks a map."""
        return all(r.is_bound for r in self._regions())

    @property
    def horizon(self) -> int:
        """Largest numeric time bound: pad shorter paths to it with ``pad_to_horizon``."""
        return max((b for b in self._bounds() if isinstance(b, int)), default=0)

    @property
    def depth(self) -> int:
        """Nesting depth in reductions (an atom is 1): the soft error is <= depth*log(n)/eps."""
        raise NotImplementedError

    def __and__(self, other: Formula) -> Formula:
        return And(self, other)

    def __or__(self, other: Formula) -> Formula:
        return Or(self, other)

    def __str__(self) -> str:
        return self.to_text()

    def to_text(self) -> str:
        raise NotImplementedError

    # implemented by subclasses
    def _eval(self, x: torch.Tensor, last: int, eps: float | None) -> torch.Tensor:
        raise NotImplementedError

    def _regions(self) -> Iterator[Region]:
        raise NotImplementedError

    def _bounds(self) -> Iterator[Bound]:
        raise NotImplementedError


def _check_bound(b, which: str) -> Bound:
    if isinstance(b, str) and b == T:
        return T
    if isinstance(b, bool) or not isinstance(b, (int, np.integer)) or b < 0:
        raise SpecError(f"time bound {which} must be a non-negative integer or T, got {b!r}")
    return int(b)


@dataclass(frozen=True)
class _Temporal(Formula):
    t1: Bound
    t2: Bound
    region: Region
    op: ClassVar[str] = ""

    def __post_init__(self):
        t1, t2 = _check_bound(self.t1, "t1"), _check_bound(self.t2, "t2")
        if isinstance(t1, int) and isinstance(t2, int) and t1 > t2:
            raise SpecError(f"{self.op}[{t1},{t2}]: t1 must be <= t2")
        if not isinstance(self.region, Region):
            raise SpecError(f"{self.op}: region must be a Region, got {self.region!r}")
        object.__setattr__(self, "t1", t1)
        object.__setattr__(self, "t2", t2)

    def to_text(self) -> str:
        return f"{self.op}[{self.t1},{self.t2}]({self.region.to_text()})"

    def bind(self, target, extent=None) -> Formula:
        return replace(self, region=self.region.bind(target, extent))

    @property
    def depth(self) -> int:
        return 1

    def _window(self, x: torch.Tensor, last: int) -> torch.Tensor:
        t1 = last if self.t1 == T else self.t1
        t2 = last if self.t2 == T else self.t2
        if t2 > last:
            raise SpecError(
                f"{self.to_text()} needs states up to step {t2} but the trajectory ends at "
                f"step T={last} ({last + 1} states); pad it first with "
                f"pad_to_horizon(traj, {t2}), which holds the last state"
            )
        if t1 > t2:
            raise SpecError(f"{self.to_text()}: t1={t1} > t2={t2} on a trajectory with T={last}")
        return self.region(x[..., t1 : t2 + 1, :])

    def _regions(self):
        yield self.region

    def _bounds(self):
        yield self.t1
        yield self.t2


@dataclass(frozen=True)
class Reach(_Temporal):
    """Some state in ``[t1, t2]`` is inside the region: ``max_t -P(s_t)``."""

    op: ClassVar[str] = "reach"

    def _eval(self, x, last, eps):
        return _max(-self._window(x, last), eps)


@dataclass(frozen=True)
class Avoid(_Temporal):
    """Every state in ``[t1, t2]`` is outside the region: ``min_t P(s_t)``."""

    op: ClassVar[str] = "avoid"

    def _eval(self, x, last, eps):
        return _min(self._window(x, last), eps)


@dataclass(frozen=True)
class Stay(_Temporal):
    """Every state in ``[t1, t2]`` is inside the region: ``-max_t P(s_t)``."""

    op: ClassVar[str] = "stay"

    def _eval(self, x, last, eps):
        return -_max(self._window(x, last), eps)


@dataclass(frozen=True, init=False)
class _Junction(Formula):
    children: tuple[Formula, ...]
    symbol: ClassVar[str] = ""

    def __new__(cls, *children):
        if len(children) == 1 and isinstance(children[0], Formula):
            return children[0]  # And(a) is just a
        return super().__new__(cls)

    def __init__(self, *children):
        flat: list[Formula] = []
        for c in children:
            if not isinstance(c, Formula):
                raise SpecError(f"{type(self).__name__} takes formulas, got {c!r}")
            flat.extend(c.children if type(c) is type(self) else (c,))
        if len(flat) < 2:
            raise SpecError(f"{type(self).__name__} needs at least one formula")
        object.__setattr__(self, "children", tuple(flat))

    def __getnewargs__(self):
        return self.children

    def to_text(self) -> str:
        parts = [
            f"({c.to_text()})" if isinstance(c, _Junction) else c.to_text() for c in self.children
        ]
        return f" {self.symbol} ".join(parts)

    def bind(self, target, extent=None) -> Formula:
        return type(self)(*(c.bind(target, extent) for c in self.children))

    @property
    def depth(self) -> int:
        return 1 + max(c.depth for c in self.children)

    def _stack(self, x, last, eps):
        return torch.stack([c._eval(x, last, eps) for c in self.children], dim=-1)

    def _regions(self):
        for c in self.children:
            yield from c._regions()

    def _bounds(self):
        for c in self.children:
            yield from c._bounds()


@dataclass(frozen=True, init=False)
class And(_Junction):
    """All children hold: ``min`` of their robustness."""

    symbol: ClassVar[str] = "&"

    def _eval(self, x, last, eps):
        return _min(self._stack(x, last, eps), eps)


@dataclass(frozen=True, init=False)
class Or(_Junction):
    """Some child holds: ``max`` of their robustness."""

    symbol: ClassVar[str] = "|"

    def _eval(self, x, last, eps):
        return _max(self._stack(x, last, eps), eps)


# --- padding ------------------------------------------------------------------------------


def pad_to_horizon(traj, horizon: int):
    """Hold the last state so the trajectory has at least ``horizon + 1`` states.

    Takes ``(T+1, d)`` or ``(B, T+1, d)`` (NumPy or torch, differentiable), or a list of
    ``(T_i+1, d)`` paths of different lengths, which it stacks into ``(B, max(horizon,
    max T_i) + 1, d)``. Longer trajectories are returned unchanged, never truncated.
    """
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 0:
        raise SpecError(f"horizon must be a non-negative integer, got {horizon!r}")
    if isinstance(traj, (list, tuple)):
        if not traj:
            raise SpecError("pad_to_horizon got an empty list of paths")
        h = max([horizon] + [len(p) - 1 for p in traj])
        padded = [pad_to_horizon(p, h) for p in traj]
        if all(isinstance(p, torch.Tensor) for p in padded):
            return torch.stack(padded)
        return np.stack([np.asarray(p) for p in padded])
    is_torch = isinstance(traj, torch.Tensor)
    x = traj if is_torch else np.asarray(traj)
    if x.ndim not in (2, 3) or x.shape[-2] == 0:
        raise SpecError(
            f"trajectory must be (T+1, d) or (B, T+1, d) with T+1 >= 1, got {tuple(x.shape)}"
        )
    missing = horizon + 1 - x.shape[-2]
    if missing <= 0:
        return x
    last = x[..., -1:, :]
    if is_torch:
        reps = (1,) * (x.ndim - 2) + (missing, 1)
        return torch.cat([x, last.repeat(*reps)], dim=-2)
    return np.concatenate([x, np.repeat(last, missing, axis=-2)], axis=-2)


# --- parser -------------------------------------------------------------------------------

_TOKEN = re.compile(
    r"(?P<ws>\s+)"
    r"|(?P<num>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)"
    r"|(?P<name>[A-Za-z_][A-Za-z_0-9]*)"
    r"|(?P<punct>[\[\](),&|])"
)
_OPS = {"reach": Reach, "avoid": Avoid, "stay": Stay}


@dataclass(frozen=True)
class _Tok:
    kind: str  # "num", "name", "punct", "end"
    text: str
    pos: int


def _tokenize(text: str) -> list[_Tok]:
    toks, pos = [], 0
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:
            raise SpecSyntaxError(f"unexpected character {text[pos]!r}", text, pos)
        if m.lastgroup != "ws":
            toks.append(_Tok(m.lastgroup, m.group(), pos))
        pos = m.end()
    toks.append(_Tok("end", "", len(text)))
    return toks


class _Parser:
    def __init__(self, text: str):
        self.text = text
        self.toks = _tokenize(text)
        self.i = 0

    def error(self, message: str, tok: _Tok | None = None) -> SpecSyntaxError:
        tok = tok or self.peek()
        return SpecSyntaxError(message, self.text, tok.pos)

    def peek(self) -> _Tok:
        return self.toks[self.i]

    def take(self) -> _Tok:
        tok = self.toks[self.i]
        self.i += 1
        return tok

    def expect(self, punct: str, after: str) -> _Tok:
        tok = self.peek()
        if tok.kind != "punct" or tok.text != punct:
            raise self.error(f"expected '{punct}' {after}, found {_describe(tok)}")
        return self.take()

    def parse(self) -> Formula:
        if self.peek().kind == "end":
            raise self.error("empty formula: expected reach, avoid, stay or '('")
        phi = self.disjunction()
        if self.peek().kind != "end":
            raise self.error(f"unexpected {_describe(self.peek())} after a complete formula")
        return phi

    def disjunction(self) -> Formula:
        parts = [self.conjunction()]
        while self.peek().text == "|" and self.peek().kind == "punct":
            self.take()
            parts.append(self.conjunction())
        return Or(*parts)

    def conjunction(self) -> Formula:
        parts = [self.atom()]
        while self.peek().text == "&" and self.peek().kind == "punct":
            self.take()
            parts.append(self.atom())
        return And(*parts)

    def atom(self) -> Formula:
        tok = self.peek()
        if tok.kind == "punct" and tok.text == "(":
            self.take()
            phi = self.disjunction()
            self.expect(")", "to close the '(' at column " + str(tok.pos + 1))
            return phi
        if tok.kind == "name" and tok.text in _OPS:
            self.take()
            self.expect("[", f"after '{tok.text}'")
            t1_tok = self.peek()
            t1 = self.bound()
            self.expect(",", "between the two time bounds")
            t2 = self.bound()
            self.expect("]", "after the time bounds")
            if isinstance(t1, int) and isinstance(t2, int) and t1 > t2:
                raise self.error(f"time window [{t1},{t2}] has t1 > t2", t1_tok)
            self.expect("(", f"before the region of '{tok.text}'")
            region = self.region()
            self.expect(")", "after the region")
            return _OPS[tok.text](t1, t2, region)
        raise self.error(f"expected reach, avoid, stay or '(', found {_describe(tok)}")

    def bound(self) -> Bound:
        tok = self.take()
        if tok.kind == "name" and tok.text == "T":
            return T
        if tok.kind == "num" and tok.text.isdigit():
            return int(tok.text)
        raise self.error(
            f"expected a time bound (non-negative integer or T), found {_describe(tok)}", tok
        )

    def region(self) -> Region:
        tok = self.take()
        if tok.kind == "name" and tok.text == "obstacles":
            return Obstacles()
        if tok.kind != "name" or tok.text not in REGION_ARITY:
            names = ", ".join([*REGION_ARITY, "obstacles"])
            raise self.error(f"expected a region ({names}), found {_describe(tok)}", tok)
        make, arity = REGION_ARITY[tok.text]
        self.expect("(", f"after '{tok.text}'")
        args = [self.number()]
        while self.peek().kind == "punct" and self.peek().text == ",":
            self.take()
            args.append(self.number())
        self.expect(")", f"to close the arguments of '{tok.text}'")
        if arity is not None and len(args) != arity:
            raise self.error(f"{tok.text} takes {arity} numbers, got {len(args)}", tok)
        if arity is None and (len(args) % 2 or len(args) < 6):
            raise self.error(
                f"polygon takes x, y pairs for at least 3 vertices, got {len(args)} numbers", tok
            )
        try:
            return make(*args)
        except RegionError as err:
            raise self.error(str(err), tok) from None

    def number(self) -> float:
        tok = self.take()
        if tok.kind != "num":
            raise self.error(f"expected a number, found {_describe(tok)}", tok)
        return float(tok.text)


def _describe(tok: _Tok) -> str:
    return "end of text" if tok.kind == "end" else repr(tok.text)


def parse(text: str) -> Formula:
    """Parse the text syntax (module docstring) into a Formula; SpecSyntaxError if it fails."""
    if not isinstance(text, str):
        raise TypeError(f"parse takes a string, got {type(text).__name__}")
    return _Parser(text).parse()
