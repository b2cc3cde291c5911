"""Probability calibration of ``p_nlos``, fitted on the validation block and carried inside
the ONNX graph.

The closed loop's ``inflate`` and ``prior`` strategies read ``p_nlos`` as a probability, so it
must mean what it says: of the signals given p = 0.3, about 30 % should be NLOS. Raw model
outputs do not (a deep model trained with ``pos_weight`` over-states NLOS; trees are sharp).

- ``none``: the model's own output.
- ``platt``: p' = sigmoid(a * logit(p) + b), (a, b) by maximum likelihood (Newton's method,
  with Platt's smoothed targets) on the validation block.
- ``isotonic``: the non-decreasing step function of p that best fits the validation labels
  (pool-adjacent-violators), applied as the piecewise-linear curve through its knots, clamped
  at the ends.

Both are monotone, so they keep the ranking (PR-AUC) and move only the scale. :meth:`Calibrator.apply`
is the numpy form; :func:`calibrated_graph` appends the same computation (in float64) to a
model's ONNX graph, after its ``p_nlos`` output, so every consumer of the artifact gets the
calibrated probability without knowing about it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gnss_outliers.features.lazy import lazy_module

# graph building only (export): fitting and applying a calibration need neither
onnx = lazy_module("onnx")
special = lazy_module("scipy.special")

CALIBRATIONS = ("none", "platt", "isotonic")
_EPS = 1e-6


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, np.float64), _EPS, 1.0 - _EPS)
    return np.log(p) - np.log1p(-p)


@dataclass(frozen=True)
class Calibrator:
    """A fitted calibration map: ``method`` and its parameters (``a``, ``b`` for Platt; the
    knots ``x``, ``y`` for isotonic)."""

    method: str = "none"
    params: dict = field(default_factory=dict)

    def apply(self, p) -> np.ndarray:
        p = np.asarray(p, np.float64)
        if self.method == "none":
            return p
        if self.method == "platt":
            return special.expit(self.params["a"] * _logit(p) + self.params["b"])
        return np.interp(p, self.params["x"], self.params["y"])

    def to_state(self) -> dict:
        return {"method": self.method, "params": self.params}

    @classmethod
    def from_state(cls, state: dict | None) -> "Calibrator":
        state = state or {}
        return cls(state.get("method", "none"), dict(state.get("params", {})))


def fit_platt(y, p, iterations: int = 50) -> Calibrator:
    """Platt scaling on logit(p): Newton's method on the log loss with Platt's targets
    (N+ + 1) / (N+ + 2) and 1 / (N- + 2)."""
    y = np.asarray(y, bool)
    z = _logit(p)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    t = np.where(y, (n_pos + 1.0) / (n_pos + 2.0), 1.0 / (n_neg + 2.0))
    a, b = 1.0, 0.0
    for _ in range(iterations):
        q = special.expit(a * z + b)
        g = np.array([np.sum((q - t) * z), np.sum(q - t)])
        w = q * (1.0 - q) + 1e-12
        h = np.array([[np.sum(w * z * z), np.sum(w * z)], [np.sum(w * z), np.sum(w)]])
        step = np.linalg.solve(h + 1e-9 * np.eye(2), g)
        a, b = a - step[0], b - step[1]
        if np.max(np.abs(step)) < 1e-10:
            break
    return Calibrator("platt", {"a": float(a), "b": float(b)})


MAX_KNOTS = 64


def fit_isotonic(y, p, max_knots: int = MAX_KNOTS) -> Calibrator:
    """Pool-adjacent-violators on the validation rows sorted by p; knots at each pooled
    block's lowest and highest p (one knot for a single-valued block). More than
    ``max_knots`` knots are thinned to the curve's values at ``max_knots`` quantiles of the
    validation p (ends included): still monotone, and the graph stays small."""
    p = np.asarray(p, np.float64)
    y = np.asarray(y, np.float64)
    order = np.argsort(p, kind="stable")
    ps, ys = p[order], y[order]
    # blocks of equal p first, then pool adjacent blocks while their means decrease
    uniq, start = np.unique(ps, return_index=True)
    sums = np.add.reduceat(ys, start)
    counts = np.diff(np.r_[start, len(ps)]).astype(np.float64)
    stack: list[list[float]] = []          # [sum, count, lowest p, highest p]
    for u, sm, cn in zip(uniq.tolist(), sums.tolist(), counts.tolist()):
        stack.append([sm, cn, u, u])
        while len(stack) > 1 and stack[-2][0] / stack[-2][1] > stack[-1][0] / stack[-1][1]:
            top = stack.pop()
            stack[-1][0] += top[0]
            stack[-1][1] += top[1]
            stack[-1][3] = top[3]
    lo = [blk[2] for blk in stack]
    hi = [blk[3] for blk in stack]
    means = [blk[0] / blk[1] for blk in stack]
    xs, vs = [], []
    for a, b, m in zip(lo, hi, means):
        xs.append(a)
        vs.append(m)
        if b > a:
            xs.append(b)
            vs.append(m)
    if len(xs) > max_knots:
        grid = np.unique(np.quantile(ps, np.linspace(0.0, 1.0, max_knots)))
        vs = list(np.interp(grid, xs, vs))
        xs = list(grid)
    return Calibrator("isotonic", {"x": [float(v) for v in xs], "y": [float(v) for v in vs]})


def fit_calibrator(method: str, y, p) -> Calibrator:
    """The calibration ``method`` fitted on labels ``y`` and raw probabilities ``p``
    (identity when ``none``, when a class is missing or when there are no rows)."""
    if method not in CALIBRATIONS:
        raise ValueError(f"unknown calibration '{method}'; known: {list(CALIBRATIONS)}")
    y = np.asarray(y, bool)
    if method == "none" or len(y) == 0 or y.all() or not y.any():
        return Calibrator()
    return fit_platt(y, p) if method == "platt" else fit_isotonic(y, p)


def calibrated_graph(model: onnx.ModelProto, calibrator: Calibrator,
                     output: str = "p_nlos") -> onnx.ModelProto:
    """``model`` with ``calibrator`` applied to its output ``output`` inside the graph (the
    graph's output keeps its name, shape and float32 type)."""
    if calibrator.method == "none":
        return model
    opset = {o.domain or "": o.version for o in model.opset_import}
    if opset.get("", 0) < 13:
        raise ValueError(f"calibration needs ONNX opset >= 13, the graph has {opset.get('')}")
    m = onnx.ModelProto()
    m.CopyFrom(model)
    g = m.graph
    raw = f"{output}_uncalibrated"
    for node in g.node:
        node.output[:] = [raw if o == output else o for o in node.output]
        node.input[:] = [raw if i == output else i for i in node.input]
    nodes, inits = [], []

    def const(name, value):
        inits.append(onnx.helper.make_tensor(name, onnx.TensorProto.DOUBLE, np.shape(value),
                                        np.asarray(value, np.float64).ravel().tolist()))
        return name

    def op(kind, inputs, out, **attrs):
        nodes.append(onnx.helper.make_node(kind, inputs, [out], **attrs))
        return out

    pd_ = op("Cast", [raw], "cal_p64", to=onnx.TensorProto.DOUBLE)
    if calibrator.method == "platt":
        pc = op("Clip", [pd_, const("cal_eps", _EPS), const("cal_1m_eps", 1.0 - _EPS)], "cal_pc")
        one = const("cal_one", 1.0)
        z = op("Sub", [op("Log", [pc], "cal_logp"),
                       op("Log", [op("Sub", [one, pc], "cal_q")], "cal_logq")], "cal_z")
        z = op("Add", [op("Mul", [z, const("cal_a", calibrator.params["a"])], "cal_az"),
                       const("cal_b", calibrator.params["b"])], "cal_azb")
        out64 = op("Sigmoid", [z], "cal_out64")
    else:
        # f(p) = y0 + sum_k slope_k * (clip(p, x_k, x_k+1) - x_k): the curve through the knots
        x = np.asarray(calibrator.params["x"], np.float64)
        y = np.asarray(calibrator.params["y"], np.float64)
        if len(x) < 2:
            out64 = op("Add", [op("Mul", [pd_, const("cal_zero", 0.0)], "cal_p0"),
                               const("cal_y0", float(y[0]))], "cal_out64")
        else:
            dx = np.diff(x)
            slope = np.divide(np.diff(y), dx, out=np.zeros_like(dx), where=dx > 0)
            pu = op("Unsqueeze", [pd_, const_i64(inits, "cal_axis", [-1])], "cal_pu")
            lo, hi = const("cal_lo", x[:-1]), const("cal_hi", x[1:])
            seg = op("Sub", [op("Min", [op("Max", [pu, lo], "cal_max"), hi], "cal_min"), lo],
                     "cal_seg")
            inc = op("ReduceSum", [op("Mul", [seg, const("cal_slope", slope)], "cal_inc"),
                                   const_i64(inits, "cal_red", [-1])], "cal_sum", keepdims=0)
            out64 = op("Add", [inc, const("cal_y0", float(y[0]))], "cal_out64")
    op("Cast", [out64], output, to=onnx.TensorProto.FLOAT)
    g.node.extend(nodes)
    g.initializer.extend(inits)
    return m


def const_i64(inits: list, name: str, value) -> str:
    """An int64 initializer (axes of Unsqueeze and ReduceSum)."""
    inits.append(onnx.helper.make_tensor(name, onnx.TensorProto.INT64, [len(value)], list(value)))
    return name
