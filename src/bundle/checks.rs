//! Manifest checks shared by both bundle kinds ([`super::Manifest`] and
//! [`super::ActionManifest`]): the name, the configs' sizes, plain and distinct file names, hashes,
//! and the normalisation and action bounds.

use std::path::Path;

use super::manifest::{MAX_CONFIG_LIST, MAX_CONFIG_SIZE, Normalization};
use crate::error::BundleError;

/// A [`BundleError::Invalid`] for `field` of the manifest at `path`.
pub(super) fn invalid(path: &Path, field: &str, reason: String) -> BundleError {
    BundleError::Invalid { path: path.to_path_buf(), field: field.to_string(), reason }
}

/// `[A-Za-z0-9._-]{1,128}`.
pub(super) fn name(path: &Path, name: &str) -> Result<(), BundleError> {
    if name.is_empty() || name.len() > 128 || !name.chars().all(|c| c.is_ascii_alphanumeric() || "._-".contains(c)) {
        return Err(invalid(path, "name", format!("must match [A-Za-z0-9._-]{{1,128}}, got {name:?}")));
    }
    Ok(())
}

/// Every width in 1..=4096.
pub(super) fn dims(path: &Path, dims: &[(&str, usize)]) -> Result<(), BundleError> {
    for &(field, v) in dims {
        if v == 0 || v > 4096 {
            return Err(invalid(path, field, format!("must be in 1..=4096, got {v}")));
        }
    }
    Ok(())
}

/// Each network config field equals the manifest's own width: `(field, got, want)`.
pub(super) fn agree(path: &Path, checks: &[(&str, usize, usize)]) -> Result<(), BundleError> {
    for &(field, got, want) in checks {
        if got != want {
            return Err(invalid(path, field, format!("is {got}, the manifest says {want}")));
        }
    }
    Ok(())
}

/// The first value of a network config beyond [`MAX_CONFIG_SIZE`] / [`MAX_CONFIG_LIST`], as
/// (`.key` path, reason). Bounding them keeps a hostile manifest from making network
/// construction loop or allocate without end before the weight files are compared with it.
fn oversized(v: &serde_json::Value, at: &str) -> Option<(String, String)> {
    match v {
        serde_json::Value::Number(n) if n.as_u64().is_some_and(|n| n > MAX_CONFIG_SIZE) => {
            Some((at.to_string(), format!("must be at most {MAX_CONFIG_SIZE}, got {n}")))
        }
        serde_json::Value::Array(a) if a.len() > MAX_CONFIG_LIST => {
            Some((at.to_string(), format!("lists at most {MAX_CONFIG_LIST} entries, got {}", a.len())))
        }
        serde_json::Value::Array(a) => a.iter().enumerate().find_map(|(i, x)| oversized(x, &format!("{at}[{i}]"))),
        serde_json::Value::Object(m) => m.iter().find_map(|(k, x)| oversized(x, &format!("{at}.{k}"))),
        _ => None,
    }
}

/// Every config within the size limits: `(field, serialised config)`.
pub(super) fn config_sizes(path: &Path, configs: Vec<(&str, serde_json::Result<serde_json::Value>)>) -> Result<(), BundleError> {
    for (field, cfg) in configs {
        let cfg = cfg.map_err(|e| invalid(path, field, e.to_string()))?;
        if let Some((key, reason)) = oversized(&cfg, "") {
            return Err(invalid(path, &format!("{field}{key}"), reason));
        }
    }
    Ok(())
}

/// Plain (no separators, no leading dot) and distinct file names: `(field, file)`.
pub(super) fn files(path: &Path, files: &[(&str, &String)]) -> Result<(), BundleError> {
    for (i, (field, file)) in files.iter().enumerate() {
        let plain =
            !file.is_empty() && !file.starts_with('.') && file.chars().all(|c| c.is_ascii_alphanumeric() || "._-".contains(c));
        if !plain {
            return Err(invalid(path, field, format!("must be a plain file name, got {file:?}")));
        }
        if files[..i].iter().any(|(_, f)| f == file) {
            return Err(invalid(path, field, format!("{file:?} is used by two networks")));
        }
    }
    Ok(())
}

/// Every hash a 64-digit hex SHA-256: `(field, hash)`.
pub(super) fn hashes(path: &Path, hashes: &[(&str, &String)]) -> Result<(), BundleError> {
    for (field, h) in hashes {
        if h.len() != 64 || !h.chars().all(|c| c.is_ascii_hexdigit()) {
            return Err(invalid(path, field, format!("must be a 64-digit hex SHA-256, got {h:?}")));
        }
    }
    Ok(())
}

/// Normalisation and action bounds: the right lengths, finite, positive standard deviations,
/// every lower bound below its upper bound.
pub(super) fn normalization(
    path: &Path,
    norm: &Normalization,
    low: &[f32],
    high: &[f32],
    obs_dim: usize,
    act_dim: usize,
) -> Result<(), BundleError> {
    for (field, v, len) in [
        ("normalization.obs_mean", &norm.obs_mean[..], obs_dim),
        ("normalization.obs_std", &norm.obs_std[..], obs_dim),
        ("normalization.act_mean", &norm.act_mean[..], act_dim),
        ("normalization.act_std", &norm.act_std[..], act_dim),
        ("action_low", low, act_dim),
        ("action_high", high, act_dim),
    ] {
        if v.len() != len {
            return Err(invalid(path, field, format!("has length {}, expected {len}", v.len())));
        }
        if v.iter().any(|x| !x.is_finite()) {
            return Err(invalid(path, field, "holds a non-finite value".into()));
        }
    }
    for (field, v) in [("normalization.obs_std", &norm.obs_std), ("normalization.act_std", &norm.act_std)] {
        if v.iter().any(|&x| x <= 0.0) {
            return Err(invalid(path, field, "must be strictly positive".into()));
        }
    }
    if low.iter().zip(high).any(|(l, h)| l >= h) {
        return Err(invalid(path, "action_low", "every lower bound must be below its upper bound".into()));
    }
    Ok(())
}
