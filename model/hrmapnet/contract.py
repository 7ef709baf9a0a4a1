"""The I/O contract v1 (model/README.md), checked on an ONNX file: every mismatch at once."""

import onnx

# name -> (ONNX element type, shape; None = any size, a string = the same size everywhere)
INPUTS = {
    "images": (onnx.TensorProto.FLOAT, [1, "N_cam", 3, "H", "W"]),
    "ego2img": (onnx.TensorProto.FLOAT, [1, "N_cam", 4, 4]),
    "local_map": (onnx.TensorProto.FLOAT, [1, 3, 200, 100]),
    "prior_pos": (onnx.TensorProto.INT64, [1, "K"]),
    "prior_label": (onnx.TensorProto.FLOAT, [1, "K", 3]),
    "prior_mask": (onnx.TensorProto.BOOL, [1, "K"]),
}
OUTPUTS = {
    "scores": (onnx.TensorProto.FLOAT, [1, "Q", 3]),
    "points": (onnx.TensorProto.FLOAT, [1, "Q", 20, 2]),
}


def _dims(value_info):
    return [d.dim_value if d.HasField("dim_value") else (d.dim_param or None) for d in value_info.type.tensor_type.shape.dim]


def check_contract(path: str):
    """Returns the list of mismatches (empty when the file satisfies the contract)."""
    model = onnx.load(path, load_external_data=False)
    problems = []
    sizes = {}
    for kind, expected, actual in (
        ("input", INPUTS, {v.name: v for v in model.graph.input}),
        ("output", OUTPUTS, {v.name: v for v in model.graph.output}),
    ):
        for name in actual:
            if name not in expected:
                problems.append(f"unexpected {kind} '{name}'")
        for name, (dtype, shape) in expected.items():
            if name not in actual:
                problems.append(f"missing {kind} '{name}'")
                continue
            v = actual[name]
            got_type = v.type.tensor_type.elem_type
            if got_type != dtype:
                problems.append(
                    f"{kind} '{name}': dtype {onnx.TensorProto.DataType.Name(got_type)}, expected {onnx.TensorProto.DataType.Name(dtype)}"
                )
            dims = _dims(v)
            if len(dims) != len(shape):
                problems.append(f"{kind} '{name}': rank {len(dims)}, expected {len(shape)} {shape}")
                continue
            for axis, (want, got) in enumerate(zip(shape, dims)):
                if isinstance(want, int):
                    if got != want:
                        problems.append(f"{kind} '{name}': dim {axis} is {got}, expected {want}")
                elif isinstance(got, int):
                    if sizes.setdefault(want, got) != got:
                        problems.append(f"{kind} '{name}': dim {axis} ({want}) is {got}, elsewhere {sizes[want]}")
    if "K" in sizes and sizes["K"] != 5000:
        problems.append(f"K is {sizes['K']}; the contract's K is 5000 (or dynamic)")
    return problems
