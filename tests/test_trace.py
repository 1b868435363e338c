"""The law as an expression graph (firmware_model/trace.py): what a trace records, what it
folds and shares, the guards it proves idle (and those it must keep), and the branches on
traced values it refuses."""
import math

import numpy as np
import pytest

from ppaftc.firmware.trace import BOOL, FLOAT, FLT_MIN, INT, Graph, TraceError, reachable
from ppaftc.discrete.controller import ControllerConfig, _alpha1
from ppaftc.discrete.ops import SCALAR


def evaluate(node, inputs: dict):
    """The value of a traced node for named inputs, in float64 (a reference interpreter)."""
    from ppaftc.firmware.trace import OPS
    values = {}
    for n in reachable([node]):
        if n.op == "const":
            values[n.index] = n.value
        elif n.op == "input":
            values[n.index] = inputs[n.args[0]]
        else:
            values[n.index] = OPS[n.op][0](*(values[a.index] for a in n.args))
    return values[node.index]


def test_constants_fold_and_equal_operations_are_one_node():
    g = Graph()
    x = g.input("x")
    a = (x * (2.0 * 3.0)) + 1.0
    b = (x * 6.0) + 1.0
    assert a is b
    assert (g.const(2.0) * 3.0).value == 6.0
    assert x + 0.0 is x and 1.0 * x is x and (x * 0.0).value == 0.0


def test_zero_and_negative_zero_are_different_constants():
    g = Graph()
    assert g.const(0.0) is not g.const(-0.0)
    assert math.copysign(1.0, g.ops().copysign(1.0, g.const(-0.0)).value) == -1.0


def test_a_branch_on_a_traced_value_is_refused_with_the_way_out():
    g = Graph()
    x = g.input("x")
    with pytest.raises(TraceError, match="ops.where"):
        if x > 0.0:
            pass
    with pytest.raises(TraceError):
        max(x, 1.0)
    with pytest.raises(TraceError):
        g.ops().sin(x)


def test_a_choice_on_a_constant_condition_keeps_one_branch():
    g = Graph()
    ops = g.ops()
    x, y = g.input("x"), g.input("y")
    assert ops.where(True, x, y) is x and ops.where(g.const(False), x, y) is y
    assert (g.const(True) & (x > y)) is (x > y)
    assert (x > y).kind == BOOL


def test_guards_that_cannot_act_are_removed_and_the_others_kept():
    g = Graph()
    ops = g.ops()
    k = g.input("s->k", INT, lower=1.0)
    h = 1e-3
    t = k * h
    assert ops.maximum(t, 0.0) is t                 # t = k h >= h > 0
    assert ops.maximum(t, h) is t
    assert (t > 0.0).value is True
    assert ops.maximum(t - h, 0.0) is t - h         # k >= 1: t - h >= 0 (monotonic rounding)
    assert (t - h > 0.0).kind == BOOL and not (t - h > 0.0).is_const   # k = 1 gives 0
    # x >= 0 is known, but x = 0 is possible: a guard against dividing by 0 stays
    x = ops.abs(g.input("x"))
    guarded = ops.maximum(x, 1e-300)
    assert guarded is not x and g.bound(guarded) == FLT_MIN
    assert ops.maximum(g.input("y"), 0.0).op == "maximum"


def test_the_traced_virtual_control_computes_what_the_law_computes():
    """_alpha1 traced, then evaluated, against _alpha1 run on floats (with the braking curve)."""
    cfg = ControllerConfig(voltage_limit=24.0, braking_fraction=1.0)
    g = Graph()
    names = ("e", "mu", "rate", "D1", "width", "dyd", "omega")
    nodes = [g.input(n) for n in names]
    traced = _alpha1(cfg, *nodes[:6], g.ops(), nodes[6])
    rng = np.random.default_rng(3)
    for _ in range(200):
        values = dict(zip(names, (rng.normal(0, 0.05), rng.uniform(0, 25), rng.uniform(0, 25),
                                  rng.uniform(0, 10), rng.uniform(0.5, 5), rng.normal(0, 2),
                                  rng.choice([0.0, rng.uniform(0, 0.2)]))))
        expected = _alpha1(cfg, *(values[n] for n in names[:6]), SCALAR, values["omega"])
        got = [evaluate(t, values) if not isinstance(t, (int, float)) else t for t in traced]
        assert got == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_whole_powers_unroll_and_others_are_refused():
    g = Graph()
    x = g.input("x")
    assert evaluate(x ** 3, {"x": 1.5}) == 1.5 ** 3
    with pytest.raises(TraceError):
        x ** 0.5
    assert (x ** 0).value == 1.0 and x.kind == FLOAT
