"""Export the float MLP of each body half to ONNX (opset 17) and check it with onnxruntime.

Graph per half: ``features`` (N, n_features*4) float32 — the reference-relative canonical feature
quaternions of :mod:`.features`, flattened — → Gemm → Clip(-1, 1) → ... → Gemm → ``raw``
(N, n_out*4), plus ``quaternions`` (N, n_out, 4), the per-quaternion normalised output (still
relative to the output reference; ``onnx.json`` beside the graphs carries both references).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from sparsepose.core import quaternion as qt
from sparsepose.core.body import HALVES
from sparsepose.core.errors import SparseposeError
from sparsepose.core.fileio import atomic_path, check_writable
from sparsepose.core.model import HalfModel, PoseModel, mlp_forward

OPSET = 17
TOLERANCE = 1e-5
NORM_EPS = 1e-12


def half_graph(hm: HalfModel, name: str) -> onnx.ModelProto:
    if not hm.layers:
        raise SparseposeError(f"the {name} half has no MLP layers to export (only MLP models export to ONNX)")
    inits, nodes = [], []
    x = "features"
    for i, layer in enumerate(hm.layers):
        w, b = f"W{i}", f"B{i}"
        inits += [
            numpy_helper.from_array(layer.weight.astype(np.float32), w),
            numpy_helper.from_array(layer.bias.astype(np.float32), b),
        ]
        y = "raw" if i == len(hm.layers) - 1 else f"z{i}"
        nodes.append(helper.make_node("Gemm", [x, w, b], [y], transB=1, name=f"dense{i}"))
        if layer.hidden:
            nodes.append(helper.make_node("Clip", [y, "lo", "hi"], [f"h{i}"], name=f"hardtanh{i}"))
            y = f"h{i}"
        x = y
    n_out = len(hm.layout.outputs)
    inits += [
        numpy_helper.from_array(np.array(-1.0, np.float32), "lo"),
        numpy_helper.from_array(np.array(1.0, np.float32), "hi"),
        numpy_helper.from_array(np.array([-1, n_out, 4], np.int64), "qshape"),
        numpy_helper.from_array(np.array(NORM_EPS, np.float32), "eps"),
    ]
    nodes += [
        helper.make_node("Reshape", ["raw", "qshape"], ["q"], name="per_quaternion"),
        helper.make_node("ReduceL2", ["q"], ["norm"], axes=[-1], keepdims=1, name="norm"),
        helper.make_node("Max", ["norm", "eps"], ["safe_norm"], name="safe_norm"),
        helper.make_node("Div", ["q", "safe_norm"], ["quaternions"], name="normalise"),
    ]
    graph = helper.make_graph(
        nodes,
        f"sparsepose_{name}",
        [helper.make_tensor_value_info("features", TensorProto.FLOAT, ["N", hm.n_inputs])],
        [
            helper.make_tensor_value_info("raw", TensorProto.FLOAT, ["N", hm.n_outputs]),
            helper.make_tensor_value_info("quaternions", TensorProto.FLOAT, ["N", n_out, 4]),
        ],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="sparsepose")
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def check_with_onnxruntime(proto: onnx.ModelProto, hm: HalfModel, samples: int = 256, seed: int = 0) -> float:
    """Largest abs difference between onnxruntime and the numpy forward pass; raises above 1e-5."""
    import onnxruntime as ort

    rng = np.random.default_rng(seed)
    feats = qt.canonical(qt.normalize(rng.normal(size=(samples, hm.layout.n_features, 4))))
    x = feats.reshape(samples, -1).astype(np.float32)
    sess = ort.InferenceSession(proto.SerializeToString(), providers=["CPUExecutionProvider"])
    raw, quats = sess.run(["raw", "quaternions"], {"features": x})
    ref = mlp_forward(hm.layers, x)
    ref_q = qt.normalize(ref.reshape(samples, -1, 4))
    err = float(max(np.abs(raw - ref).max(), np.abs(quats - ref_q).max()))
    if err > TOLERANCE:
        raise SparseposeError(
            f"ONNX export of the {hm.layout.half} half differs from the model by {err:.2e} (> {TOLERANCE:g})"
        )
    return err


def export_model(model: PoseModel, out_dir: Path, overwrite: bool = False) -> list[Path]:
    """Write ``upper.onnx``, ``lower.onnx`` (halves with outputs) and ``onnx.json`` into ``out_dir``."""
    if model.kind != "mlp":
        raise SparseposeError(f"only MLP models export to ONNX; this model is {model.kind!r}")
    out_dir = Path(out_dir)
    targets = [out_dir / f"{h}.onnx" for h in HALVES if model.halves[h].layout.outputs]
    targets.append(out_dir / "onnx.json")
    for t in targets:
        check_writable(t, overwrite)
    info: dict = {"model_hash": model.content_hash, "config": model.config.to_json(), "opset": OPSET, "halves": {}}
    written = []
    for half in HALVES:
        hm = model.halves[half]
        if not hm.layout.outputs:
            continue
        proto = half_graph(hm, half)
        err = check_with_onnxruntime(proto, hm)
        path = out_dir / f"{half}.onnx"
        with atomic_path(path, overwrite) as tmp:
            tmp.write_bytes(proto.SerializeToString())
        written.append(path)
        info["halves"][half] = {
            "file": path.name,
            "inputs": list(hm.layout.inputs),
            "feature_segments": list(hm.layout.feature_segments),
            "outputs": list(hm.layout.outputs),
            "input_ref": hm.input_ref.tolist(),
            "output_ref": hm.output_ref.tolist(),
            "max_abs_error_vs_numpy": err,
        }
    path = out_dir / "onnx.json"
    with atomic_path(path, overwrite) as tmp:
        tmp.write_text(json.dumps(info, indent=1))
    written.append(path)
    return written
