//! HRMapNet through ONNX Runtime (`ort`, the library loaded at run time from
//! `ORT_DYLIB_PATH`): the runtime, the model contract v1 of `model/README.md`, and
//! [`OnnxPerception`], which builds the inputs from camera frames and priors, runs the model on
//! CUDA when asked and available (CPU otherwise) and decodes the outputs into elements.

mod contract;
mod decode;
mod frame;
mod perception;
mod runtime;

pub use contract::{check_contract, ContractReport, TensorSpec};
pub use decode::{decode_predictions, ScoredElement, DEFAULT_SCORE_THRESHOLD};
pub use frame::{default_rig, CameraFrame};
pub use perception::{Execution, ModelSpec, OnnxOptions, OnnxPerception, OnnxTimings};
pub use runtime::{environment, ORT_DYLIB_ENV};
