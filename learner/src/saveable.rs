//! Components that save and restore their own tensors (the way Acme's `Saveable` works): SAC
//! its four networks and three optimisers, PPO its network and optimiser, the reward ensemble
//! its members and optimiser, REED its SPR networks. Each names its tensors itself
//! (`sac.actor.*`, `opt.ens.*`, …); the run's checkpoint (`core::checkpoint`) gathers them.
//! A leaf of the crate: the algorithms depend on it, it on nothing of theirs.

use tch::Tensor;

/// A component that saves and restores its own tensors.
pub trait Saveable {
    /// Every tensor of its state, each under a name unique in the checkpoint.
    fn save(&self) -> Vec<(String, Tensor)>;
    /// Its state back from `all` (as [`Saveable::save`] named it), copied into the existing
    /// networks; a tensor missing or shaped otherwise is refused.
    fn restore(&mut self, all: &[(String, Tensor)]) -> Result<(), StateError>;
}

/// Why a component's state could not be restored.
#[derive(Debug, thiserror::Error)]
pub enum StateError {
    #[error("no `{0}`")]
    Missing(String),
    #[error("`{key}` is {saved:?}, the network's {network:?}")]
    Shape { key: String, saved: Vec<i64>, network: Vec<i64> },
    #[error("optimiser `{prefix}`: {source}")]
    Optimiser {
        prefix: String,
        #[source]
        source: crate::optim::OptimStateError,
    },
}

/// Variables of a VarStore under `prefix.`.
pub(crate) fn vars(prefix: &str, vs: &tch::nn::VarStore) -> Vec<(String, Tensor)> {
    vs.variables().into_iter().map(|(n, t)| (format!("{prefix}.{n}"), t)).collect()
}

/// Copies every variable of `vs` from `all`'s `prefix.NAME`: each must be there, shaped as
/// the network's.
pub(crate) fn load_vars(prefix: &str, vs: &mut tch::nn::VarStore, all: &[(String, Tensor)]) -> Result<(), StateError> {
    tch::no_grad(|| {
        for (name, mut var) in vs.variables() {
            let key = format!("{prefix}.{name}");
            let src = all.iter().find(|(n, _)| *n == key).map(|(_, t)| t).ok_or(StateError::Missing(key.clone()))?;
            if src.size() != var.size() {
                return Err(StateError::Shape { key, saved: src.size(), network: var.size() });
            }
            var.copy_(&src.to_device(var.device()));
        }
        Ok(())
    })
}

/// `state`'s tensors named `prefix.NAME`.
pub(crate) fn with_prefix(prefix: &str, state: Vec<(String, Tensor)>) -> Vec<(String, Tensor)> {
    state.into_iter().map(|(n, t)| (format!("{prefix}.{n}"), t)).collect()
}

/// The tensors of `all` under `prefix.`, the prefix taken off.
pub(crate) fn strip_prefix(prefix: &str, all: &[(String, Tensor)]) -> Vec<(String, Tensor)> {
    let p = format!("{prefix}.");
    all.iter().filter_map(|(n, t)| n.strip_prefix(&p).map(|k| (k.to_string(), t.shallow_clone()))).collect()
}

/// An optimiser's state under `prefix.`, back from `all`.
pub(crate) fn load_optimiser(
    prefix: &str,
    opt: &mut crate::optim::Optim,
    all: &[(String, Tensor)],
) -> Result<(), StateError> {
    opt.load_state(&strip_prefix(prefix, all))
        .map_err(|source| StateError::Optimiser { prefix: prefix.to_string(), source })
}
