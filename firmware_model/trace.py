"""The float law as an expression graph, traced once per configuration.

``controller.controller_update`` is written against ``ops.Ops`` and Python's
arithmetic operators.  Run over a :class:`Graph`'s ops with :class:`Node`
values in place of floats, it does not compute a command: every operation
records a node, so that its result is the law's data flow for one
configuration (the configuration's constants folded in, its switches such as
the braking curve resolved).  ``float32.py`` emits C from that graph; this
module knows nothing of C.

A branch of the law on a traced value (``if x > 0``, ``max(a, b)``) cannot be
traced and raises :class:`TraceError`: the law writes such choices with
``ops.where`` (which is also what lets it run over numpy arrays).

Every operation is also logged with the part of the law that asked for it (``section``):
the function of the controller module that the composition (``evaluate_law``,
``controller_update``) called, such as ``funnel_stage``, or the composition itself.  A
trace's log is in the law's own order, so the emitter writes the step stage by stage.
"""
from __future__ import annotations

import math
import operator
import sys

import numpy as np
from typing import Any, Callable

from ppaftc.discrete import controller
from ppaftc.discrete.ops import Ops

# kinds of value: a float, a boolean (a comparison), an integer (the sample counter)
FLOAT, BOOL, INT = "f", "b", "i"


class TraceError(TypeError):
    """The law did something with a traced value that has no place in a graph."""


def _fold_where(c, a, b):
    return a if c else b


def _fold_clip(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


def _fold_max(a, b):
    return b if b > a else a


def _fold_min(a, b):
    return b if b < a else a


# op -> (how a constant operand list folds, the kind of the result; None: the operands')
OPS: dict[str, tuple[Callable[..., Any], str | None]] = {
    "add": (operator.add, None), "sub": (operator.sub, None), "mul": (operator.mul, None),
    "div": (operator.truediv, FLOAT), "neg": (operator.neg, None),
    "lt": (operator.lt, BOOL), "le": (operator.le, BOOL), "gt": (operator.gt, BOOL),
    "ge": (operator.ge, BOOL), "eq": (operator.eq, BOOL), "ne": (operator.ne, BOOL),
    "and": (lambda a, b: bool(a) and bool(b), BOOL), "or": (lambda a, b: bool(a) or bool(b), BOOL),
    "not": (lambda a: not a, BOOL),
    "tanh": (math.tanh, FLOAT), "sqrt": (math.sqrt, FLOAT), "cosh": (math.cosh, FLOAT),
    "abs": (abs, None), "copysign": (math.copysign, FLOAT), "round": (round, FLOAT),
    "floor": (math.floor, FLOAT), "isfinite": (math.isfinite, BOOL),
    "maximum": (_fold_max, None), "minimum": (_fold_min, None), "clip": (_fold_clip, None),
    "where": (_fold_where, None),
}


class Node:
    """One value of the traced law: an operation on other nodes, an input or a constant."""

    __slots__ = ("graph", "op", "args", "kind", "index")

    def __init__(self, graph: "Graph", op: str, args: tuple, kind: str, index: int) -> None:
        self.graph, self.op, self.args, self.kind, self.index = graph, op, args, kind, index

    @property
    def is_const(self) -> bool:
        return self.op == "const"

    @property
    def value(self):
        if not self.is_const:
            raise TraceError("not a constant")
        return self.args[0]

    def __repr__(self) -> str:
        if self.is_const:
            return f"Node(const {self.args[0]!r})"
        if self.op == "input":
            return f"Node(input {self.args[0]})"
        return f"Node({self.op} #{self.index})"

    # the law's arithmetic
    def __add__(self, o): return self.graph.apply("add", self, o)
    def __radd__(self, o): return self.graph.apply("add", o, self)
    def __sub__(self, o): return self.graph.apply("sub", self, o)
    def __rsub__(self, o): return self.graph.apply("sub", o, self)
    def __mul__(self, o): return self.graph.apply("mul", self, o)
    def __rmul__(self, o): return self.graph.apply("mul", o, self)
    def __truediv__(self, o): return self.graph.apply("div", self, o)
    def __rtruediv__(self, o): return self.graph.apply("div", o, self)
    def __neg__(self): return self.graph.apply("neg", self)
    def __pos__(self): return self
    def __abs__(self): return self.graph.apply("abs", self)
    def __lt__(self, o): return self.graph.apply("lt", self, o)
    def __le__(self, o): return self.graph.apply("le", self, o)
    def __gt__(self, o): return self.graph.apply("gt", self, o)
    def __ge__(self, o): return self.graph.apply("ge", self, o)
    def __eq__(self, o): return self.graph.apply("eq", self, o)  # type: ignore[override]
    def __ne__(self, o): return self.graph.apply("ne", self, o)  # type: ignore[override]
    def __and__(self, o): return self.graph.apply("and", self, o)
    def __rand__(self, o): return self.graph.apply("and", o, self)
    def __or__(self, o): return self.graph.apply("or", self, o)
    def __ror__(self, o): return self.graph.apply("or", o, self)
    def __invert__(self): return self.graph.apply("not", self)
    __hash__ = object.__hash__

    def __pow__(self, n):
        if not isinstance(n, int) or isinstance(n, bool) or n < 0:
            raise TraceError(f"only whole non-negative powers can be traced, not ** {n!r}")
        result = self.graph.const(1.0)
        for _ in range(n):
            result = result * self
        return result

    def __bool__(self):
        raise TraceError("the law branches on a traced value; write the choice with ops.where")

    def __float__(self):
        raise TraceError("a traced value has no number yet")

    __int__ = __index__ = __float__


class SampleIndex(Node):
    """The sample counter k of a trace of the running law (k >= 1): ``k == 0`` is False,
    so the trace takes the law's branch for every sample after the first."""

    __slots__ = ()

    def __eq__(self, o):  # type: ignore[override]
        if isinstance(o, int) and not isinstance(o, bool) and o == 0:
            return False
        return super().__eq__(o)

    __hash__ = Node.__hash__


def _kind_of(value) -> str:
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return BOOL
    if isinstance(value, int):
        return INT
    return FLOAT


class Graph:
    """The nodes of one or more traces.  Equal operations on equal operands are one
    node (so a value the law computes twice is computed once), constant operands
    are folded in float64, and a few identities that hold for finite values
    (x + 0, x * 1, x * 0, a choice between equal values) are applied."""

    def __init__(self) -> None:
        self.nodes: list[Node] = []
        self._interned: dict[tuple, Node] = {}
        # node index -> a proven lower bound of its value as float32 computes it
        # (rounding is monotonic, so bounds propagate through + and * of non-negative
        # values); it removes guards that cannot act, such as max(t, 0) of t = k h
        self.lower: dict[int, float] = {}
        # every operation the law asked for, in its order, with the section that asked
        # (a node computed again is logged again: each trace has its own order)
        self.log: list[tuple[Node, str | None]] = []

    def _make(self, op: str, args: tuple, kind: str, cls=Node) -> Node:
        # constants by their exact bits (0.0 and -0.0 differ for copysign)
        key = (op, *((a.index if isinstance(a, Node) else
                      ("c", type(a).__name__, a.hex() if isinstance(a, float) else a))
                     for a in args))
        found = self._interned.get(key)
        if found is not None:
            return found
        node = cls(self, op, args, kind, len(self.nodes))
        self.nodes.append(node)
        self._interned[key] = node
        bound = _lower_bound(self, op, args, kind)
        if bound is not None:
            self.lower[node.index] = bound
        return node

    def bound(self, node: Node) -> float | None:
        if node.is_const:
            return float32_value(node.value) if node.kind == FLOAT else float(node.value)
        return self.lower.get(node.index)

    def const(self, value) -> Node:
        kind = _kind_of(value)
        value = bool(value) if kind == BOOL else int(value) if kind == INT else float(value)
        return self._make("const", (value,), kind)

    def input(self, name: str, kind: str = FLOAT, lower: float | None = None) -> Node:
        """A value the step reads (an input or a state field), named as the emitter reads
        it; ``lower``: a bound the caller guarantees (the sample counter k >= 1)."""
        node = self._make("input", (name,), kind, SampleIndex if kind == INT else Node)
        if lower is not None:
            self.lower[node.index] = lower
        return node

    def node(self, value) -> Node:
        if isinstance(value, Node):
            if value.graph is not self:
                raise TraceError("a node of another graph")
            return value
        if isinstance(value, (bool, int, float)) or type(value).__name__ in ("bool_", "float64"):
            return self.const(value)
        raise TraceError(f"cannot trace a value of type {type(value).__name__}")

    def apply(self, op: str, *operands) -> Node:
        args = tuple(self.node(a) for a in operands)
        fold, kind = OPS[op]
        if all(a.is_const for a in args):
            return self.const(fold(*(a.value for a in args)))
        simpler = _simplify(self, op, args)
        if simpler is not None:
            return simpler
        if kind is None:
            kinds = {a.kind for a in (args[1:] if op == "where" else args)}
            kind = FLOAT if FLOAT in kinds else INT if INT in kinds else BOOL
        node = self._make(op, args, kind)
        self.log.append((node, law_section(sys._getframe(1))))
        return node

    def ops(self) -> Ops:
        """The ``Ops`` that record into this graph (time-only terms are traced too)."""
        def fn(op):
            return lambda *a: self.apply(op, *a)
        return Ops("trace", fn("tanh"), fn("sqrt"), fn("cosh"), fn("abs"), fn("where"),
                   fn("maximum"), fn("clip"), fn("copysign"), _untraceable("sin"),
                   _untraceable("cos"), _untraceable("mod"), fn("minimum"), fn("round"),
                   fn("isfinite"), fn("floor"))


def law_section(frame) -> str | None:
    """The part of the law running in ``frame`` and its callers: the outermost function of
    the controller module below the composition (a stage such as ``funnel_stage``, or a
    helper the composition calls itself), else the composition's function, else None."""
    called = None
    while frame is not None:
        if frame.f_globals.get("__name__") == controller.__name__:
            name = frame.f_code.co_name
            if name in controller.COMPOSITION:
                return called or name
            called = name
        frame = frame.f_back
    return called


def _untraceable(name: str):
    def refuse(*_):
        raise TraceError(f"the law's trace has no {name}")
    return refuse


FLT_MIN = float(np.finfo(np.float32).tiny)
FLT_MAX = float(np.finfo(np.float32).max)


def float32_value(x: float) -> float:
    """The float32 constant that stands for x in the kernel: x rounded once, except that
    a non-zero x below FLT_MIN stays non-zero (FLT_MIN: a guard against a division by
    zero) and a finite x beyond float32 is infinity."""
    if math.isnan(x) or math.isinf(x):
        return x
    if abs(x) > FLT_MAX:
        return math.copysign(math.inf, x)
    if 0.0 < abs(x) < FLT_MIN:
        return math.copysign(FLT_MIN, x)
    return _f32(x)


def _f32(x: float) -> float:
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        return float(np.float32(x))


def _lower_bound(g: Graph, op: str, args: tuple, kind: str) -> float | None:
    """A lower bound of op(args) from its operands' (None: none known), computed in
    float32 as the kernel computes the value itself."""
    low = [g.bound(a) if isinstance(a, Node) else None for a in args]
    if op == "maximum":
        known = [b for b in low if b is not None]
        return max(known) if known else None
    if op in ("abs",) or (op == "mul" and args[0] is args[1]):
        return 0.0
    if op == "sqrt":
        return 0.0 if low[0] is None or low[0] < 0 else _f32(np.sqrt(np.float32(low[0])))
    if None in low or kind == BOOL:
        return None
    if op == "add":
        return _f32(np.float32(low[0]) + np.float32(low[1]))
    if op == "sub" and args[1].is_const:
        return _f32(np.float32(low[0]) - np.float32(g.bound(args[1])))
    if op == "mul" and low[0] >= 0 and low[1] >= 0:
        return _f32(np.float32(low[0]) * np.float32(low[1]))
    if op == "div" and low[0] >= 0 and low[1] > 0:
        return 0.0
    return None


def _simplify(g: Graph, op: str, args: tuple[Node, ...]) -> Node | None:
    """A node equal to op(args) for finite operands, or None."""
    def is_(node: Node, value) -> bool:
        return node.is_const and node.value == value and node.kind != BOOL
    if op in ("maximum", "gt", "ge") and args[1].is_const:
        low = g.bound(args[0])
        if low is not None and (low > g.bound(args[1]) or
                                (op != "gt" and low == g.bound(args[1]))):
            return args[0] if op == "maximum" else g.const(True)   # the guard cannot act
    if op == "where":
        cond, a, b = args
        if cond.is_const:
            return a if cond.value else b
        return a if a is b else None
    if op == "clip" and args[1].is_const and args[2].is_const and args[1].value == args[2].value:
        return args[2]          # a band of width 0 (e.g. a deadband that is off)
    if op == "add":
        return args[1] if is_(args[0], 0) else args[0] if is_(args[1], 0) else None
    if op == "sub":
        if is_(args[1], 0):
            return args[0]
        return g.apply("neg", args[1]) if is_(args[0], 0) else None
    if op == "mul":
        for a, b in (args, args[::-1]):
            if is_(a, 1):
                return b
            if is_(a, 0) and b.kind == FLOAT:
                return g.const(0.0)
        return None
    if op == "div":
        return args[0] if is_(args[1], 1) and args[0].kind == FLOAT else None
    if op in ("and", "or"):
        for a, b in (args, args[::-1]):
            if a.is_const:
                return b if bool(a.value) == (op == "and") else g.const(op == "or")
    return None


def reachable(outputs) -> list[Node]:
    """The nodes the outputs depend on, each after its operands (emission order)."""
    order: list[Node] = []
    seen: set[int] = set()
    for root in outputs:
        stack = [(root, False)]
        while stack:
            node, expanded = stack.pop()
            if node.index in seen:
                continue
            if expanded or node.op in ("const", "input"):
                seen.add(node.index)
                order.append(node)
                continue
            stack.append((node, True))
            stack.extend((a, False) for a in reversed(node.args) if a.index not in seen)
    return order
