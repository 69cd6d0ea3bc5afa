//! The policy's forward pass in plain Rust, for actors: they act with the weights the learner
//! broadcasts (safetensors bytes) and never link libtorch.
//!
//! SAC's network is B-Pref's `DiagGaussianActor`: an MLP `trunk.0, trunk.2, ...` with ReLU
//! between layers, whose output splits into the mean μ and a raw log-std squashed into
//! `log_std_bounds`; the action is `tanh(μ)` (deterministic) or `tanh(μ + σ·ε)`.
//! PPO's is stable-baselines3's `MlpPolicy` actor: observations normalised by the learner's
//! running statistics, an MLP `pi.0, pi.2, ...` with tanh between layers giving μ, a
//! state-independent `log_std`; the env gets `clip(μ + σ·ε, −1, 1)`.

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PolicyError {
    #[error("policy weights are not valid safetensors: {0}")]
    Format(String),
    #[error("policy weights have no '{0}'")]
    Missing(String),
    #[error("'{name}' has shape {got:?}, expected {want}")]
    Shape { name: String, got: Vec<usize>, want: String },
    #[error("'{0}' is not f32")]
    Dtype(String),
    #[error("{what} has {got} values, expected {want}")]
    Len { what: &'static str, want: usize, got: usize },
    #[error("'{name}'[{index}] is {value}: policy weights must be finite")]
    NotFinite { name: String, index: usize, value: f32 },
}

/// Up to this many rows, the forward pass uses dot products instead of a GEMM.
const SMALL_BATCH: usize = 4;

/// Σ a·b with 16 independent accumulators, so the compiler vectorises it; AVX2+FMA when the
/// CPU has it (detected at run time: actor binaries stay portable across hosts).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the features were just detected.
            return unsafe { dot_avx2(a, b) };
        }
    }
    dot_portable(a, b)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dot_avx2(a: &[f32], b: &[f32]) -> f32 {
    dot_kernel::<true>(a, b)
}

fn dot_portable(a: &[f32], b: &[f32]) -> f32 {
    dot_kernel::<false>(a, b)
}

/// `FMA` only where the hardware has it: elsewhere `mul_add` would be a slow library call.
#[inline(always)]
fn dot_kernel<const FMA: bool>(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 16];
    let (ca, cb) = (a.chunks_exact(16), b.chunks_exact(16));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..16 {
            acc[k] = if FMA { x[k].mul_add(y[k], acc[k]) } else { acc[k] + x[k] * y[k] };
        }
    }
    acc.iter().sum::<f32>() + tail
}

#[derive(Debug, Clone)]
struct Layer {
    /// `[output, input]`, row-major, as PyTorch stores `nn.Linear.weight`.
    w: Vec<f32>,
    b: Vec<f32>,
    input: usize,
    output: usize,
}

/// What the network's output means.
#[derive(Debug, Clone)]
enum Head {
    /// SAC: the output is `[μ, raw log-std]`; the log-std is squashed into the bounds and the
    /// action is `tanh` of the draw.
    TanhGaussian { log_std_bounds: (f32, f32) },
    /// PPO: the output is μ; the log-std is a learned vector of its own, and the env gets the
    /// draw clipped into [−1, 1].
    ClippedGaussian { log_std: Vec<f32> },
}

/// VecNormalize's observation transform: `clip((o − μ) / √(σ² + ε), ±10)`.
#[derive(Debug, Clone)]
struct ObsNorm {
    mean: Vec<f32>,
    inv_std: Vec<f32>,
}

/// Stable-baselines3's `VecNormalize` constants.
pub const OBS_NORM_EPS: f32 = 1e-8;
pub const OBS_NORM_CLIP: f32 = 10.0;

#[derive(Debug, Clone)]
pub struct Policy {
    layers: Vec<Layer>,
    /// Between hidden layers: ReLU (SAC) or tanh (PPO).
    tanh_hidden: bool,
    head: Head,
    obs_norm: Option<ObsNorm>,
}

fn f32s(view: &safetensors::tensor::TensorView, name: &str) -> Result<Vec<f32>, PolicyError> {
    if view.dtype() != safetensors::Dtype::F32 {
        return Err(PolicyError::Dtype(name.to_string()));
    }
    let values: Vec<f32> = view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    // A NaN weight would make every action NaN: such a policy is refused whole.
    if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(PolicyError::NotFinite { name: name.to_string(), index, value });
    }
    Ok(values)
}

/// Layers `{prefix}.{0,2,4,...}.{weight,bias}`, each input the previous output.
fn read_layers(st: &safetensors::SafeTensors, prefix: &str) -> Result<Vec<Layer>, PolicyError> {
    let mut layers: Vec<Layer> = Vec::new();
    for k in 0.. {
        let (wn, bn) = (format!("{prefix}.{}.weight", 2 * k), format!("{prefix}.{}.bias", 2 * k));
        let Ok(w) = st.tensor(&wn) else { break };
        let b = st.tensor(&bn).map_err(|_| PolicyError::Missing(bn.clone()))?;
        let &[output, input] = w.shape() else {
            return Err(PolicyError::Shape { name: wn, got: w.shape().to_vec(), want: "[out, in]".into() });
        };
        if let Some(prev) = layers.last()
            && prev.output != input
        {
            return Err(PolicyError::Shape {
                name: wn,
                got: w.shape().to_vec(),
                want: format!("[_, {}]", prev.output),
            });
        }
        if b.shape() != [output] {
            return Err(PolicyError::Shape { name: bn, got: b.shape().to_vec(), want: format!("[{output}]") });
        }
        layers.push(Layer { w: f32s(&w, &wn)?, b: f32s(&b, &bn)?, input, output });
    }
    if layers.is_empty() {
        return Err(PolicyError::Missing(format!("{prefix}.0.weight")));
    }
    Ok(layers)
}

fn vector(st: &safetensors::SafeTensors, name: &str, len: usize) -> Result<Vec<f32>, PolicyError> {
    let t = st.tensor(name).map_err(|_| PolicyError::Missing(name.to_string()))?;
    if t.shape() != [len] {
        return Err(PolicyError::Shape { name: name.to_string(), got: t.shape().to_vec(), want: format!("[{len}]") });
    }
    f32s(&t, name)
}

/// The safetensors header key of a SAC actor's log-std clamp, `"lo,hi"` (the learner writes
/// its `sac.log_std_bounds`).
pub const LOG_STD_BOUNDS_KEY: &str = "log_std_bounds";

/// B-Pref's `log_std_bounds`, for SAC actors saved without the key.
pub const DEFAULT_LOG_STD_BOUNDS: (f32, f32) = (-5.0, 2.0);

/// The clamp in a header, checked: two finite numbers, the first below the second.
fn log_std_bounds(bytes: &[u8]) -> Result<(f32, f32), PolicyError> {
    let (_, meta) = safetensors::SafeTensors::read_metadata(bytes).map_err(|e| PolicyError::Format(e.to_string()))?;
    let Some(text) = meta.metadata().as_ref().and_then(|m| m.get(LOG_STD_BOUNDS_KEY)) else {
        return Ok(DEFAULT_LOG_STD_BOUNDS);
    };
    let bad = || PolicyError::Format(format!("`{LOG_STD_BOUNDS_KEY}` = {text:?}: want \"lo,hi\", finite, lo < hi"));
    let (lo, hi) = text.split_once(',').ok_or_else(bad)?;
    let (lo, hi): (f32, f32) = (lo.trim().parse().map_err(|_| bad())?, hi.trim().parse().map_err(|_| bad())?);
    if !(lo.is_finite() && hi.is_finite() && lo < hi) {
        return Err(bad());
    }
    Ok((lo, hi))
}

impl Policy {
    /// Reads a SAC actor (`trunk.{0,2,4,...}`, its log-std clamp from the header) or a PPO
    /// policy (`pi.{0,2,...}`, `log_std`, and `obs_norm.mean`/`obs_norm.var` when it
    /// normalises observations) from safetensors bytes.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Policy, PolicyError> {
        let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| PolicyError::Format(e.to_string()))?;
        if st.tensor("pi.0.weight").is_ok() {
            let layers = read_layers(&st, "pi")?;
            let (od, ad) = (layers[0].input, layers.last().expect("non-empty").output);
            let log_std = vector(&st, "log_std", ad)?;
            let obs_norm = match st.tensor("obs_norm.mean") {
                Err(_) => None,
                Ok(_) => {
                    let mean = vector(&st, "obs_norm.mean", od)?;
                    let var = vector(&st, "obs_norm.var", od)?;
                    Some(ObsNorm { mean, inv_std: var.iter().map(|v| 1.0 / (v + OBS_NORM_EPS).sqrt()).collect() })
                }
            };
            return Ok(Policy { layers, tanh_hidden: true, head: Head::ClippedGaussian { log_std }, obs_norm });
        }
        let layers = read_layers(&st, "trunk")?;
        let l = layers.last().expect("non-empty");
        if l.output % 2 != 0 {
            return Err(PolicyError::Shape {
                name: format!("trunk.{}.weight", 2 * (layers.len() - 1)),
                got: vec![l.output, l.input],
                want: "an even output (mean and log-std)".into(),
            });
        }
        let log_std_bounds = log_std_bounds(bytes)?;
        Ok(Policy { layers, tanh_hidden: false, head: Head::TanhGaussian { log_std_bounds }, obs_norm: None })
    }

    /// A PPO policy: its actions are clipped Gaussian draws, and the learner needs the draws.
    pub fn is_ppo(&self) -> bool {
        matches!(self.head, Head::ClippedGaussian { .. })
    }

    pub fn obs_dim(&self) -> usize {
        self.layers[0].input
    }

    pub fn act_dim(&self) -> usize {
        let out = self.layers.last().map_or(0, |l| l.output);
        if self.is_ppo() { out } else { out / 2 }
    }

    /// Actions for `n = obs.len() / obs_dim` observations (row-major) into `out` (`n × act_dim`):
    /// without noise the mean action, with standard-normal `noise` (`n × act_dim`) a draw —
    /// `tanh(μ)`/`tanh(μ + σ·ε)` for SAC, `clip(μ + σ·ε, ±1)` for PPO.
    pub fn act(&self, obs: &[f32], noise: Option<&[f32]>, out: &mut [f32]) -> Result<(), PolicyError> {
        self.draw(obs, noise, out)?;
        let ppo = self.is_ppo();
        out.iter_mut().for_each(|x| *x = if ppo { x.clamp(-1.0, 1.0) } else { x.tanh() });
        Ok(())
    }

    /// The Gaussian draw `μ + σ·ε` (μ without noise) before squashing or clipping: what PPO's
    /// log-probability is of.
    pub fn draw(&self, obs: &[f32], noise: Option<&[f32]>, out: &mut [f32]) -> Result<(), PolicyError> {
        let (od, ad) = (self.obs_dim(), self.act_dim());
        if !obs.len().is_multiple_of(od) {
            return Err(PolicyError::Len { what: "observations", want: od * (obs.len() / od + 1), got: obs.len() });
        }
        let n = obs.len() / od;
        if out.len() != n * ad {
            return Err(PolicyError::Len { what: "action buffer", want: n * ad, got: out.len() });
        }
        if let Some(e) = noise
            && e.len() != n * ad
        {
            return Err(PolicyError::Len { what: "noise", want: n * ad, got: e.len() });
        }
        let mut h = obs.to_vec();
        if let Some(norm) = &self.obs_norm {
            for row in h.chunks_exact_mut(od) {
                for ((x, m), s) in row.iter_mut().zip(&norm.mean).zip(&norm.inv_std) {
                    *x = ((*x - m) * s).clamp(-OBS_NORM_CLIP, OBS_NORM_CLIP);
                }
            }
        }
        for (i, l) in self.layers.iter().enumerate() {
            let mut next: Vec<f32> = (0..n).flat_map(|_| l.b.iter().copied()).collect();
            if n <= SMALL_BATCH {
                // A few rows: dot products along W's contiguous rows beat a packed GEMM.
                for r in 0..n {
                    let x = &h[r * l.input..(r + 1) * l.input];
                    for (j, y) in next[r * l.output..(r + 1) * l.output].iter_mut().enumerate() {
                        *y += dot(&l.w[j * l.input..(j + 1) * l.input], x);
                    }
                }
            } else {
                // next (n × out) += h (n × in) · Wᵀ (in × out); Wᵀ[i][j] = W[j][i].
                // SAFETY: the slices hold exactly the sizes and strides given.
                unsafe {
                    matrixmultiply::sgemm(
                        n,
                        l.input,
                        l.output,
                        1.0,
                        h.as_ptr(),
                        l.input as isize,
                        1,
                        l.w.as_ptr(),
                        1,
                        l.input as isize,
                        1.0,
                        next.as_mut_ptr(),
                        l.output as isize,
                        1,
                    );
                }
            }
            if i + 1 < self.layers.len() {
                if self.tanh_hidden {
                    next.iter_mut().for_each(|x| *x = x.tanh());
                } else {
                    next.iter_mut().for_each(|x| *x = x.max(0.0));
                }
            }
            h = next;
        }
        let width = h.len() / n.max(1);
        for r in 0..n {
            let row = &h[r * width..(r + 1) * width];
            for j in 0..ad {
                let mu = row[j];
                out[r * ad + j] = match (noise, &self.head) {
                    (None, _) => mu,
                    (Some(e), Head::TanhGaussian { log_std_bounds: (lo, hi) }) => {
                        let log_std = lo + 0.5 * (hi - lo) * (row[ad + j].tanh() + 1.0);
                        mu + log_std.exp() * e[r * ad + j]
                    }
                    (Some(e), Head::ClippedGaussian { log_std }) => mu + log_std[j].exp() * e[r * ad + j],
                };
            }
        }
        Ok(())
    }
}

/// A standard normal draw (Box–Muller; one of the pair is enough): the noise actors and the
/// single-process driver act with, one definition so both draw alike.
pub fn standard_normal(rng: &mut impl rand::Rng) -> f32 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}
