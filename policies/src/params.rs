//! Trainable parameters: a named, ordered set of candle `Var`s, initialised from the project's own
//! RNG instead of candle's unseedable one. Models are built from [`Params::var_builder`] exactly as
//! from a `VarMap`, in candle's usual style.

use crate::rng::Rng;
use crate::{PolicyError, Result};
use candle_core::{DType, Device, Shape, Tensor, Var};
use candle_nn::VarBuilder;
use candle_nn::init::{FanInOut, Init, NormalOrUniform};
use candle_nn::var_builder::SimpleBackend;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard};

/// A model's parameters. Cloning shares them (as `VarMap` does).
#[derive(Debug, Clone)]
pub struct Params {
    vars: Arc<Mutex<BTreeMap<String, Var>>>,
    rng: Arc<Mutex<Rng>>,
    device: Device,
}

fn poisoned<T>(_: T) -> candle_core::Error {
    candle_core::Error::Msg("parameter store lock poisoned by a panic".into())
}

impl Params {
    /// An empty store whose new variables are drawn from `seed`.
    pub fn new(seed: u64, device: &Device) -> Self {
        Self {
            vars: Arc::new(Mutex::new(BTreeMap::new())),
            rng: Arc::new(Mutex::new(Rng::new(seed))),
            device: device.clone(),
        }
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    fn lock(&self) -> Result<MutexGuard<'_, BTreeMap<String, Var>>> {
        Ok(self.vars.lock().map_err(poisoned)?)
    }

    /// A `VarBuilder` that creates (or returns) variables in this store.
    pub fn var_builder(&self) -> VarBuilder<'static> {
        VarBuilder::from_backend(Box::new(self.clone()), DType::F32, self.device.clone())
    }

    /// The variables, sorted by name.
    pub fn vars(&self) -> Result<Vec<(String, Var)>> {
        Ok(self.lock()?.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
    }

    /// A `VarBuilder` over the variables' values as plain tensors that share their storage: a
    /// module built from it reads every later update (variables are set in place) but its
    /// forward records no graph, for a network that takes no gradient (JIF's EMA teacher).
    pub fn read_only(&self) -> Result<VarBuilder<'static>> {
        let values = self.lock()?.iter().map(|(k, v)| (k.clone(), v.as_tensor().detach())).collect();
        Ok(VarBuilder::from_tensors(values, DType::F32, &self.device))
    }

    /// The current values, by name.
    pub fn tensors(&self) -> Result<BTreeMap<String, Tensor>> {
        Ok(self
            .lock()?
            .iter()
            .map(|(k, v)| Ok((k.clone(), v.as_tensor().copy()?)))
            .collect::<candle_core::Result<_>>()?)
    }

    /// The current values of the variables whose names start with `prefix` (`"encoder."`, say),
    /// by their full names.
    pub fn tensors_with_prefix(&self, prefix: &str) -> Result<BTreeMap<String, Tensor>> {
        Ok(self.tensors()?.into_iter().filter(|(k, _)| k.starts_with(prefix)).collect())
    }

    /// Number of scalar parameters.
    pub fn count(&self) -> Result<usize> {
        Ok(self.lock()?.values().map(|v| v.elem_count()).sum())
    }

    /// Overwrites every variable with the value of the same name in `tensors`. The names and
    /// shapes must match exactly: a missing, extra or reshaped tensor is an error naming it.
    pub fn load_tensors(&self, tensors: &BTreeMap<String, Tensor>) -> Result<()> {
        self.load_prefixed("", tensors, true).map(|_| ())
    }

    /// Overwrites the variables named `prefix` + name with `tensors` (names relative to the
    /// prefix), returning how many were loaded. A name with no such variable or a reshaped tensor
    /// is an error naming it; with `require_all`, so is a variable under the prefix left out.
    /// Everything is checked before any variable is written, so a refused load changes nothing.
    pub fn load_prefixed(&self, prefix: &str, tensors: &BTreeMap<String, Tensor>, require_all: bool) -> Result<usize> {
        let vars = self.lock()?;
        let mut targets = Vec::with_capacity(tensors.len());
        for (name, value) in tensors {
            let var = vars
                .get(&format!("{prefix}{name}"))
                .ok_or_else(|| PolicyError::Config(format!("unexpected parameter `{name}`")))?;
            if value.dims() != var.dims() {
                return Err(PolicyError::Shape {
                    name: "parameter",
                    got: value.dims().to_vec(),
                    expected: format!("{:?} for `{name}`", var.dims()),
                });
            }
            targets.push((var, value));
        }
        if require_all
            && let Some(missing) =
                vars.keys().filter_map(|k| k.strip_prefix(prefix)).find(|name| !tensors.contains_key(*name))
        {
            return Err(PolicyError::Config(format!("missing parameter `{missing}`")));
        }
        for (var, value) in targets {
            var.set(&value.to_dtype(DType::F32)?.to_device(&self.device)?)?;
        }
        Ok(tensors.len())
    }

    /// Copies every value of `other` (same architecture) into this store.
    pub fn copy_from(&self, other: &Params) -> Result<()> {
        self.load_tensors(&other.tensors()?)
    }

    /// Exponential moving average: `self = rate * self + (1 - rate) * other`, for every variable.
    /// The variables are blended on rayon's threads, each on its own, so the values do not depend
    /// on the thread count.
    pub fn ema_update(&self, other: &Params, rate: f64) -> Result<()> {
        // The pairs are gathered under both locks, which are released before the threads start.
        let pairs = {
            let (mine, theirs) = (self.lock()?, other.lock()?);
            mine.iter()
                .map(|(name, var)| match theirs.get(name) {
                    Some(source) => Ok((var.clone(), source.clone())),
                    None => Err(PolicyError::Config(format!("EMA source lacks `{name}`"))),
                })
                .collect::<Result<Vec<_>>>()?
        };
        pairs.par_iter().try_for_each(|(var, source)| -> Result<()> {
            var.set(&kernels::blend(var.as_tensor(), source.as_tensor(), rate as f32)?)?;
            Ok(())
        })
    }

    fn init_tensor(&self, shape: &Shape, init: Init) -> candle_core::Result<Tensor> {
        let mut rng = self.rng.lock().map_err(poisoned)?;
        match init {
            Init::Const(value) => Tensor::full(value as f32, shape, &self.device),
            Init::Randn { mean, stdev } => rng.normal_tensor(shape.clone(), mean, stdev, &self.device),
            Init::Uniform { lo, up } => rng.uniform_tensor(shape.clone(), lo, up, &self.device),
            Init::Kaiming { dist, fan, non_linearity } => {
                let fan: FanInOut = fan;
                let fan = fan.for_shape(shape);
                let std = non_linearity.gain() / (fan.max(1) as f64).sqrt();
                match dist {
                    NormalOrUniform::Normal => rng.normal_tensor(shape.clone(), 0.0, std, &self.device),
                    NormalOrUniform::Uniform => {
                        let bound = 3f64.sqrt() * std;
                        rng.uniform_tensor(shape.clone(), -bound, bound, &self.device)
                    }
                }
            }
        }
    }
}

impl SimpleBackend for Params {
    fn get(&self, shape: Shape, name: &str, init: Init, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        let vars = self.vars.lock().map_err(poisoned)?;
        if let Some(var) = vars.get(name) {
            if var.shape() != &shape {
                candle_core::bail!("shape mismatch on {name}: {shape:?} <> {:?}", var.shape())
            }
            return Ok(var.as_tensor().clone());
        }
        drop(vars);
        let value = self.init_tensor(&shape, init)?.to_dtype(dtype)?.to_device(dev)?;
        let var = Var::from_tensor(&value)?;
        let tensor = var.as_tensor().clone();
        self.vars.lock().map_err(poisoned)?.insert(name.to_owned(), var);
        Ok(tensor)
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> candle_core::Result<Tensor> {
        let vars = self.vars.lock().map_err(poisoned)?;
        vars.get(name)
            .map(|v| v.as_tensor().clone())
            .ok_or_else(|| candle_core::Error::CannotFindTensor { path: name.to_owned() }.bt())
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.vars.lock().map(|v| v.contains_key(name)).unwrap_or(false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_weights_other_seed_other_weights() {
        let build = |seed| {
            let params = Params::new(seed, &Device::Cpu);
            let _ = candle_nn::linear(4, 3, params.var_builder().pp("layer")).expect("linear");
            params.tensors().expect("tensors")["layer.weight"]
                .flatten_all()
                .and_then(|t| t.to_vec1::<f32>())
                .expect("vec")
        };
        assert_eq!(build(1), build(1));
        assert_ne!(build(1), build(2));
    }

    #[test]
    fn ema_update_matches_its_formula() {
        let teacher = Params::new(0, &Device::Cpu);
        let student = Params::new(1, &Device::Cpu);
        let vb_t = teacher.var_builder();
        let vb_s = student.var_builder();
        vb_t.get_with_hints(2, "w", Init::Const(1.0)).expect("teacher var");
        vb_s.get_with_hints(2, "w", Init::Const(3.0)).expect("student var");
        teacher.ema_update(&student, 0.9).expect("ema");
        let w = teacher.tensors().expect("tensors")["w"].to_vec1::<f32>().expect("vec");
        // 0.9 * 1 + 0.1 * 3 = 1.2
        assert!(w.iter().all(|x| (x - 1.2).abs() < 1e-6), "{w:?}");
    }

    #[test]
    fn load_refuses_missing_extra_and_reshaped_tensors() {
        let params = Params::new(0, &Device::Cpu);
        params.var_builder().get_with_hints((2, 2), "w", Init::Const(0.0)).expect("var");
        let mut good = BTreeMap::new();
        good.insert("w".to_owned(), Tensor::ones((2, 2), DType::F32, &Device::Cpu).expect("ones"));
        params.load_tensors(&good).expect("load");
        let mut extra = good.clone();
        extra.insert("v".to_owned(), Tensor::ones(1, DType::F32, &Device::Cpu).expect("ones"));
        assert!(params.load_tensors(&extra).is_err());
        let mut reshaped = BTreeMap::new();
        reshaped.insert("w".to_owned(), Tensor::ones(4, DType::F32, &Device::Cpu).expect("ones"));
        assert!(matches!(params.load_tensors(&reshaped), Err(PolicyError::Shape { .. })));
        assert!(params.load_tensors(&BTreeMap::new()).is_err());
    }
}
