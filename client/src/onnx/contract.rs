//! The model contract v1 (`model/README.md`): input and output names, element types and
//! shapes, checked on a loaded model with every mismatch reported at once.

use std::collections::HashMap;
use std::fmt;

use ort::session::Session;
use ort::value::{TensorElementType, ValueType};

/// One dimension of a contract shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Dim {
    /// Exactly this size.
    Fixed(i64),
    /// Any size, the same wherever the name appears.
    Named(&'static str),
}

use Dim::{Fixed, Named};

type Spec = (&'static str, TensorElementType, &'static [Dim]);

const INPUTS: &[Spec] = &[
    (
        "images",
        TensorElementType::Float32,
        &[Fixed(1), Named("N_cam"), Fixed(3), Named("H"), Named("W")],
    ),
    (
        "ego2img",
        TensorElementType::Float32,
        &[Fixed(1), Named("N_cam"), Fixed(4), Fixed(4)],
    ),
    (
        "local_map",
        TensorElementType::Float32,
        &[Fixed(1), Fixed(3), Fixed(200), Fixed(100)],
    ),
    (
        "prior_pos",
        TensorElementType::Int64,
        &[Fixed(1), Named("K")],
    ),
    (
        "prior_label",
        TensorElementType::Float32,
        &[Fixed(1), Named("K"), Fixed(3)],
    ),
    (
        "prior_mask",
        TensorElementType::Bool,
        &[Fixed(1), Named("K")],
    ),
];

const OUTPUTS: &[Spec] = &[
    (
        "scores",
        TensorElementType::Float32,
        &[Fixed(1), Named("Q"), Fixed(3)],
    ),
    (
        "points",
        TensorElementType::Float32,
        &[Fixed(1), Named("Q"), Fixed(20), Fixed(2)],
    ),
];

/// A tensor as the model declares it (`-1` for a dynamic dimension).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorSpec {
    /// Name.
    pub name: String,
    /// Element type, as ONNX Runtime names it (`Float32`, `Int64`, ...), or the value kind.
    pub dtype: String,
    /// Dimensions; -1 where dynamic.
    pub shape: Vec<i64>,
}

impl fmt::Display for TensorSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {} {:?}", self.name, self.dtype, self.shape)
    }
}

/// What a model declares and how it compares with the contract.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ContractReport {
    /// Inputs in the model's order.
    pub inputs: Vec<TensorSpec>,
    /// Outputs in the model's order.
    pub outputs: Vec<TensorSpec>,
    /// Every mismatch (empty: the model satisfies the contract).
    pub problems: Vec<String>,
    /// The sizes of the named dimensions (N_cam, H, W, K, Q), where fixed.
    pub sizes: HashMap<&'static str, i64>,
}

impl ContractReport {
    /// The size of a named dimension (`N_cam`, `H`, `W`, `K`, `Q`), where the model fixes it.
    pub fn size(&self, name: &str) -> Option<i64> {
        self.sizes.get(name).copied()
    }
}

fn spec_of(name: &str, ty: &ValueType) -> (TensorSpec, Option<TensorElementType>) {
    match ty {
        ValueType::Tensor { ty, shape, .. } => (
            TensorSpec {
                name: name.to_owned(),
                dtype: format!("{ty:?}"),
                shape: shape.iter().copied().collect(),
            },
            Some(*ty),
        ),
        other => (
            TensorSpec {
                name: name.to_owned(),
                dtype: format!("{other:?}"),
                shape: Vec::new(),
            },
            None,
        ),
    }
}

/// Checks a loaded model against the contract.
pub fn check_contract(session: &Session) -> ContractReport {
    let mut problems = Vec::new();
    let mut sizes: HashMap<&'static str, i64> = HashMap::new();
    let mut lists = Vec::new();
    for (kind, expected, actual) in [
        ("input", INPUTS, session.inputs()),
        ("output", OUTPUTS, session.outputs()),
    ] {
        let mut specs = Vec::new();
        let mut found = HashMap::new();
        for outlet in actual {
            let (spec, ty) = spec_of(outlet.name(), outlet.dtype());
            if !expected.iter().any(|e| e.0 == outlet.name()) {
                problems.push(format!("unexpected {kind} '{}'", outlet.name()));
            }
            found.insert(outlet.name().to_owned(), (spec.clone(), ty));
            specs.push(spec);
        }
        for (name, dtype, dims) in expected {
            let Some((spec, ty)) = found.get(*name) else {
                problems.push(format!("missing {kind} '{name}'"));
                continue;
            };
            match ty {
                Some(t) if t == dtype => {}
                _ => problems.push(format!(
                    "{kind} '{name}': element type {}, expected {dtype:?}",
                    spec.dtype
                )),
            }
            if spec.shape.len() != dims.len() {
                problems.push(format!(
                    "{kind} '{name}': rank {} ({:?}), expected {}",
                    spec.shape.len(),
                    spec.shape,
                    dims.len()
                ));
                continue;
            }
            for (axis, (want, &got)) in dims.iter().zip(&spec.shape).enumerate() {
                match *want {
                    Fixed(n) if got != n => problems.push(format!(
                        "{kind} '{name}': dimension {axis} is {got}, expected {n}"
                    )),
                    Named(sym) if got >= 0 => {
                        let first = *sizes.entry(sym).or_insert(got);
                        if first != got {
                            problems.push(format!(
                                "{kind} '{name}': dimension {axis} ({sym}) is {got}, elsewhere {first}"
                            ));
                        }
                    }
                    _ => {}
                }
            }
        }
        lists.push(specs);
    }
    if let Some(k) = sizes.get("K") {
        if *k != hrmap_core::QUERY_CELLS as i64 {
            problems.push(format!("K is {k}; the contract's K is 5000 (or dynamic)"));
        }
    }
    let outputs = lists.pop().unwrap_or_default();
    let inputs = lists.pop().unwrap_or_default();
    ContractReport {
        inputs,
        outputs,
        problems,
        sizes,
    }
}
