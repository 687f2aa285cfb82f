//! Reading a weight file and checking it against what a configured network needs.

use std::collections::BTreeMap;
use std::path::Path;

use candle_nn::VarBuilder;
use safetensors::{Dtype, SafeTensors};

use super::sha256_hex;
use crate::error::BundleError;
use crate::nn::init::{ParamSpec, record_parameters};

/// Reads `path`, checks its SHA-256 against `expected_sha`, parses it as
/// safetensors and checks that its tensors are exactly `specs` (names, shapes, F32, finite).
/// Returns the file's bytes.
pub(crate) fn read_verified(
    path: &Path,
    expected_sha: &str,
    specs: &BTreeMap<String, ParamSpec>,
) -> Result<Vec<u8>, BundleError> {
    let bytes = std::fs::read(path).map_err(|source| BundleError::Io { path: path.to_path_buf(), source })?;
    let actual = sha256_hex(&bytes);
    if !actual.eq_ignore_ascii_case(expected_sha) {
        return Err(BundleError::HashMismatch {
            path: path.to_path_buf(),
            expected: expected_sha.to_string(),
            actual,
        });
    }
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|e| BundleError::Safetensors { path: path.to_path_buf(), reason: e.to_string() })?;
    let mut names: Vec<String> = st.names().into_iter().map(|s| s.to_string()).collect();
    names.sort();
    for name in specs.keys() {
        if !names.iter().any(|n| n == name) {
            return Err(BundleError::MissingTensor { path: path.to_path_buf(), tensor: name.clone() });
        }
    }
    for name in &names {
        let Some(spec) = specs.get(name) else {
            return Err(BundleError::UnexpectedTensor { path: path.to_path_buf(), tensor: name.clone() });
        };
        let view = st
            .tensor(name)
            .map_err(|e| BundleError::Safetensors { path: path.to_path_buf(), reason: e.to_string() })?;
        if view.dtype() != Dtype::F32 {
            return Err(BundleError::DtypeMismatch {
                path: path.to_path_buf(),
                tensor: name.clone(),
                expected: "F32".into(),
                found: format!("{:?}", view.dtype()),
            });
        }
        if view.shape() != spec.shape.as_slice() {
            return Err(BundleError::ShapeMismatch {
                path: path.to_path_buf(),
                tensor: name.clone(),
                expected: spec.shape.clone(),
                found: view.shape().to_vec(),
            });
        }
        let finite = view
            .data()
            .chunks_exact(4)
            .all(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_finite());
        if !finite {
            return Err(BundleError::NonFinite { path: path.to_path_buf(), tensor: name.clone() });
        }
    }
    Ok(bytes)
}

/// Verifies and builds one network from `dir/file`.
pub(crate) fn load_network<T>(
    dir: &Path,
    file: &str,
    sha: &str,
    device: &candle_core::Device,
    build: impl Fn(VarBuilder) -> candle_core::Result<T>,
) -> Result<T, BundleError> {
    let path = dir.join(file);
    let specs = record_parameters(&build).map_err(|source| BundleError::Candle { path: path.clone(), source })?;
    let bytes = read_verified(&path, sha, &specs)?;
    let vb = VarBuilder::from_buffered_safetensors(bytes, candle_core::DType::F32, device)
        .map_err(|source| BundleError::Candle { path: path.clone(), source })?;
    build(vb).map_err(|source| BundleError::Candle { path, source })
}
