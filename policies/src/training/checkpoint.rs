//! Checkpoints: one safetensors file holding named tensor groups (model weights, EMA weights,
//! optimizer moments) and, in its metadata, the config and the training state (step, RNG state).
//! Writes are atomic: a temporary file, synced, then renamed over the target, so that a crash
//! leaves the last good checkpoint in place.

use crate::rng::RngState;
use crate::{PolicyError, Result};
use candle_core::{Device, Tensor};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// Written into every checkpoint, so that other safetensors files are recognised as such.
/// Version 2 added the checksum of the tensor bytes.
const FORMAT: &str = "jif-bench-checkpoint/2";

/// The checksum of a safetensors file's tensor bytes (everything after its header), as hex.
fn tensor_checksum(bytes: &[u8]) -> Option<String> {
    let header = u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?);
    let start = 8usize.checked_add(usize::try_from(header).ok()?)?;
    Some(format!("{:016x}", scenarios::fingerprint(bytes.get(start..)?)))
}

/// Where training stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TrainingState {
    /// Optimiser steps taken.
    pub step: u64,
    pub rng: RngState,
}

/// A checkpoint read back from disk.
#[derive(Debug)]
pub struct Checkpoint {
    pub path: PathBuf,
    pub state: TrainingState,
    config_json: String,
    groups: BTreeMap<String, BTreeMap<String, Tensor>>,
}

fn problem(path: &Path, what: impl Into<String>) -> PolicyError {
    PolicyError::Checkpoint { path: path.to_owned(), problem: what.into() }
}

/// Writes `groups` of tensors with `config` and `state` to `path`, atomically.
pub fn save<C: Serialize>(
    path: &Path,
    config: &C,
    state: &TrainingState,
    groups: &[(&str, &BTreeMap<String, Tensor>)],
) -> Result<()> {
    let mut tensors: Vec<(String, Tensor)> = Vec::new();
    for (group, members) in groups {
        for (name, tensor) in members.iter() {
            tensors.push((format!("{group}/{name}"), tensor.to_device(&Device::Cpu)?.contiguous()?));
        }
    }
    let json = |value: &dyn erased::Json| value.to_json().map_err(|e| problem(path, format!("cannot serialise: {e}")));
    let mut metadata = HashMap::from([
        ("format".to_owned(), FORMAT.to_owned()),
        ("config".to_owned(), json(config)?),
        ("state".to_owned(), json(state)?),
    ]);
    let encode = |metadata: HashMap<String, String>| {
        safetensors::serialize(tensors.iter().map(|(n, t)| (n.as_str(), t)), Some(metadata))
            .map_err(|e| problem(path, format!("cannot encode: {e}")))
    };
    // The tensor bytes do not depend on the metadata: encoded once to checksum them, then again
    // with the checksum in the header.
    let checksum =
        tensor_checksum(&encode(metadata.clone())?).ok_or_else(|| problem(path, "encoded without a header"))?;
    metadata.insert("checksum".to_owned(), checksum);
    write_atomically(path, &encode(metadata)?)
}

/// Writes `bytes` to `path` atomically ([`scenarios::write_atomically`]).
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    scenarios::write_atomically(path, bytes).map_err(|source| PolicyError::Write { path: path.to_owned(), source })
}

/// Reads a checkpoint, refusing files that are missing, truncated, corrupt or not ours.
pub fn load(path: &Path, device: &Device) -> Result<Checkpoint> {
    let bytes = std::fs::read(path).map_err(|e| problem(path, format!("cannot read: {e}")))?;
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| problem(path, format!("not a readable safetensors file ({e})")))?;
    let metadata = header.metadata().clone().unwrap_or_default();
    match metadata.get("format").map(String::as_str) {
        Some(FORMAT) => {}
        Some(other) if other.starts_with("jif-bench-checkpoint/") => {
            return Err(problem(
                path,
                format!("written by another version of JIF bench ({other}; this one reads {FORMAT}): make it again"),
            ));
        }
        _ => return Err(problem(path, format!("not a JIF bench checkpoint (no `format: {FORMAT}` in its metadata)"))),
    }
    let field = |key: &str| metadata.get(key).cloned().ok_or_else(|| problem(path, format!("metadata lacks `{key}`")));
    let stored = field("checksum")?;
    let actual = tensor_checksum(&bytes).ok_or_else(|| problem(path, "truncated before its tensors"))?;
    if stored != actual {
        return Err(problem(path, format!("corrupt tensor bytes (checksum {actual}, the header says {stored})")));
    }
    let state: TrainingState =
        serde_json::from_str(&field("state")?).map_err(|e| problem(path, format!("bad training state: {e}")))?;
    let config_json = field("config")?;
    let tensors = candle_core::safetensors::load_buffer(&bytes, device)
        .map_err(|e| problem(path, format!("corrupt tensor data ({e})")))?;
    let mut groups: BTreeMap<String, BTreeMap<String, Tensor>> = BTreeMap::new();
    for (full, tensor) in tensors {
        let (group, name) =
            full.split_once('/').ok_or_else(|| problem(path, format!("tensor `{full}` has no group")))?;
        groups.entry(group.to_owned()).or_default().insert(name.to_owned(), tensor);
    }
    Ok(Checkpoint { path: path.to_owned(), state, config_json, groups })
}

impl Checkpoint {
    /// The stored config.
    pub fn config<C: DeserializeOwned>(&self) -> Result<C> {
        serde_json::from_str(&self.config_json).map_err(|e| problem(&self.path, format!("config does not parse: {e}")))
    }

    /// Refuses a checkpoint whose config differs from `expected` (resuming another run).
    pub fn check_config<C: DeserializeOwned + Serialize + PartialEq>(&self, expected: &C) -> Result<()> {
        let stored: C = self.config()?;
        if &stored != expected {
            let fields = scenarios::differing_fields(&stored, expected);
            return Err(problem(&self.path, format!("was written with another config; it differs in\n  {fields}")));
        }
        Ok(())
    }

    /// One named group of tensors.
    pub fn group(&self, name: &str) -> Result<&BTreeMap<String, Tensor>> {
        self.groups.get(name).ok_or_else(|| problem(&self.path, format!("has no `{name}` tensors")))
    }

    /// A group that may be absent (an optimizer before its first step has no moments).
    pub fn optional_group(&self, name: &str) -> BTreeMap<String, Tensor> {
        self.groups.get(name).cloned().unwrap_or_default()
    }
}

/// Serialising to JSON through a trait object, so `save` takes configs and states alike.
mod erased {
    pub trait Json {
        fn to_json(&self) -> serde_json::Result<String>;
    }
    impl<T: serde::Serialize + ?Sized> Json for T {
        fn to_json(&self) -> serde_json::Result<String> {
            serde_json::to_string(self)
        }
    }
}
