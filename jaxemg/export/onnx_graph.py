"""The exported policy as an ONNX graph, built node by node with ``onnx.helper`` (opset 17).

Graph (batch dimension symbolic, everything float32)::

  obs [batch, 58]                                   raw actor observation (SI units)
  z   = Clip((obs - obs_mean) / obs_std, -clip, clip) the training normalizer, folded in
  h   = act(MatMul(h, W_i) + b_i)                    hidden layers (Elu / x*Sigmoid(x) / Tanh / Relu)
  residuals    [batch, 12] = Clip(MatMul(h, W_loc) + b_loc, -1, 1)
  switch_logit [batch, 1]  = MatMul(h, W_switch) + b_switch
  switch_prob  [batch, 1]  = Sigmoid(switch_logit)  (deterministic crouch iff > 0.5)

The normalizer stays a Sub/Div/Clip in front of the first layer: the clip of the normalized
observation sits between the affine normalization and the first MatMul, so folding it into
that layer would not be exact. Sub and Div reproduce ``(x - mean) / sqrt(var + eps)`` of
:func:`jaxemg.rl.normalizer.normalize` operation for operation.
"""
from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from jaxemg.export.runtime import PolicyOutput, PolicyWeights

OPSET = 17
IR_VERSION = 8  # the IR version of opset 17 (onnx 1.12); readable by every onnxruntime since 1.12
INPUT = "obs"
BATCH = "batch"


def build(weights: PolicyWeights, doc: str = "", metadata: dict[str, str] | None = None) -> onnx.ModelProto:
    """ONNX model computing :class:`PolicyOutput` from the raw observation (module docstring)."""
    f32 = np.float32
    inits: list[onnx.TensorProto] = []
    nodes: list[onnx.NodeProto] = []

    def const(name: str, value) -> str:
        inits.append(numpy_helper.from_array(np.asarray(value, f32), name))
        return name

    def node(op: str, inputs: list[str], output: str, **attrs) -> str:
        nodes.append(helper.make_node(op, inputs, [output], name=output, **attrs))
        return output

    def dense(x: str, name: str, kernel: np.ndarray, bias: np.ndarray, out: str | None = None) -> str:
        y = node("MatMul", [x, const(f"{name}/kernel", kernel)], f"{name}/matmul")
        return node("Add", [y, const(f"{name}/bias", bias)], out or f"{name}/out")

    c = float(weights.obs_clip)
    x = node("Sub", [INPUT, const("normalizer/mean", weights.obs_mean)], "normalizer/centered")
    x = node("Div", [x, const("normalizer/std", weights.obs_std)], "normalizer/scaled")
    x = node("Clip", [x, const("normalizer/lo", -c), const("normalizer/hi", c)], "normalizer/clipped")
    for i, (k, b) in enumerate(weights.hidden):
        pre = dense(x, f"hidden_{i}", k, b)
        a = weights.activation
        if a == "elu":
            x = node("Elu", [pre], f"hidden_{i}/act", alpha=1.0)
        elif a in ("swish", "silu"):
            s = node("Sigmoid", [pre], f"hidden_{i}/sigmoid")
            x = node("Mul", [pre, s], f"hidden_{i}/act")
        elif a == "tanh":
            x = node("Tanh", [pre], f"hidden_{i}/act")
        elif a == "relu":
            x = node("Relu", [pre], f"hidden_{i}/act")
        else:  # PolicyWeights validates the name; keep the graph builder honest anyway
            raise ValueError(f"no ONNX lowering for activation {a!r}")
    loc = dense(x, "loc", *weights.loc)
    res, prob, logit = PolicyOutput._fields
    node("Clip", [loc, const("residuals/lo", -1.0), const("residuals/hi", 1.0)], res)
    dense(x, "switch", *weights.switch, out=logit)
    node("Sigmoid", [logit], prob)

    n = weights.obs_size
    graph = helper.make_graph(
        nodes, "jaxemg_posture_policy",
        inputs=[helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, [BATCH, n])],
        outputs=[helper.make_tensor_value_info(res, TensorProto.FLOAT, [BATCH, weights.loc[1].shape[0]]),
                 helper.make_tensor_value_info(prob, TensorProto.FLOAT, [BATCH, 1]),
                 helper.make_tensor_value_info(logit, TensorProto.FLOAT, [BATCH, 1])],
        initializer=inits, doc_string=doc)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="jaxemg",
                              doc_string=doc)
    model.ir_version = IR_VERSION
    for k, v in (metadata or {}).items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=str(k), value=str(v)))
    onnx.checker.check_model(model, full_check=True)
    return model


def save(model: onnx.ModelProto, path: str) -> None:
    onnx.save_model(model, path)
