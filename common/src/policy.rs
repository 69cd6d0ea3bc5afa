//! The policy's forward pass in plain Rust, for actors: they act with the weights the learner
//! broadcasts (safetensors bytes) and never link libtorch.
//!
//! SAC's network is B-Pref's `DiagGaussianActor`: an MLP `trunk.0, trunk.2, ...` with ReLU
//! between layers, whose output splits into the mean μ and a raw log-std squashed into
//! `log_std_bounds`; the action is `tanh(μ)` (deterministic) or `tanh(μ + σ·ε)`.
//! PPO's is stable-baselines3's `MlpPolicy` actor: observations normalised by the learner's
//! running statistics, an MLP `pi.0, pi.2, ...` with tanh between layers giving μ, a
//! state-independent `log_std`; the env gets `clip(μ + σ·ε, −1, 1)`.
//!
//! An actor file describes itself in its header's `__metadata__` ([`ActorHeader`], format
//! [`ACTOR_FORMAT_VERSION`]): enough for a reader outside reed (`examples/policy.py`, or the
//! ONNX model `reed-actor export` writes) to compute the same actions. Files from before the
//! header was written carry at most [`LOG_STD_BOUNDS_KEY`]; they load as before.

use std::collections::{BTreeMap, HashMap};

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
    #[error("the header's `{key}` = {value:?}, but {why}")]
    Header { key: &'static str, value: String, why: String },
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
    clip: f32,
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
    /// The header's `__metadata__`, as written (empty for a file without one).
    metadata: BTreeMap<String, String>,
}

/// One linear layer of a [`Policy`], `y = W·x + b`, for writers of other formats.
#[derive(Debug, Clone, Copy)]
pub struct LayerView<'a> {
    /// `[output, input]`, row-major (PyTorch's `nn.Linear.weight`).
    pub weight: &'a [f32],
    pub bias: &'a [f32],
    pub input: usize,
    pub output: usize,
}

/// A [`Policy`]'s observation normaliser: `clip((obs − mean) · inv_std, −clip, clip)`, with
/// `inv_std = 1 / √(var + ε)` as the forward pass computes it.
#[derive(Debug, Clone, Copy)]
pub struct ObsNormView<'a> {
    pub mean: &'a [f32],
    pub inv_std: &'a [f32],
    pub clip: f32,
}

/// What sits between a [`Policy`]'s hidden layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    Relu,
    Tanh,
}

impl Activation {
    pub fn as_str(self) -> &'static str {
        match self {
            Activation::Relu => "relu",
            Activation::Tanh => "tanh",
        }
    }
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
fn log_std_bounds(meta: &BTreeMap<String, String>) -> Result<(f32, f32), PolicyError> {
    let Some(text) = meta.get(LOG_STD_BOUNDS_KEY) else {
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

/// The value of the header's `format`: the file is a reed actor.
pub const ACTOR_FORMAT: &str = "reed actor";

/// The header's layout, `format_version`: a reader refuses a file of a later one.
pub const ACTOR_FORMAT_VERSION: u32 = 1;

/// The header's `architecture` for SAC's tanh-Gaussian MLP and PPO's Gaussian MLP.
pub const SAC_ARCHITECTURE: &str = "sac_tanh_gaussian_mlp";
pub const PPO_ARCHITECTURE: &str = "ppo_gaussian_mlp";

/// Which network an [`ActorHeader`] describes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ActorKind {
    /// SAC: `trunk.*` with ReLU; the last layer gives `[μ, raw log-std]`, the log-std
    /// squashed into these bounds (`sac.log_std_bounds`).
    Sac { log_std_bounds: (f64, f64) },
    /// PPO: `pi.*` with tanh giving μ, a state-independent `log_std`, and `obs_norm.mean` and
    /// `obs_norm.var` when `obs_norm`.
    Ppo { obs_norm: bool },
}

/// What an actor file says about itself: the learner writes [`ActorHeader::to_metadata`] into
/// the safetensors header's `__metadata__` (string to string), every key below.
///
/// | key | value |
/// | --- | --- |
/// | `format`, `format_version` | `reed actor`, `1` |
/// | `architecture` | `sac_tanh_gaussian_mlp` or `ppo_gaussian_mlp` |
/// | `layers` | the linear layers in order, `trunk.0,trunk.2,...` or `pi.0,pi.2,...` (`NAME.weight` `[out, in]`, `NAME.bias` `[out]`) |
/// | `obs_dim`, `act_dim`, `hidden`, `depth` | sizes: `depth` hidden layers of `hidden` units |
/// | `activation` | between layers: `relu` (SAC) or `tanh` (PPO) |
/// | `output` | the last layer's outputs: `mean,log_std` (SAC, `2·act_dim`) or `mean` (PPO) |
/// | `log_std` | how σ is formed |
/// | `log_std_bounds` | SAC: `lo,hi` |
/// | `action` | the deterministic action: `tanh(mean)` or `clip(mean, -1, 1)` |
/// | `action_sampled` | a draw, with ε ~ N(0, I) |
/// | `obs_norm` | `none`, or the formula; then `obs_norm_eps` and `obs_norm_clip` |
/// | `task` | the run's task, e.g. `walker-walk` (when known) |
/// | `reed_version`, `reed_commit` | the learner that wrote it (the commit when known) |
#[derive(Debug, Clone, PartialEq)]
pub struct ActorHeader {
    pub kind: ActorKind,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub hidden: usize,
    pub depth: usize,
    pub task: Option<String>,
    pub reed_commit: Option<String>,
}

impl ActorHeader {
    /// The `__metadata__` map (about 1 KB, beside the weights it describes).
    pub fn to_metadata(&self) -> HashMap<String, String> {
        let (prefix, activation) = match self.kind {
            ActorKind::Sac { .. } => ("trunk", Activation::Relu),
            ActorKind::Ppo { .. } => ("pi", Activation::Tanh),
        };
        let layers: Vec<String> = (0..=self.depth).map(|k| format!("{prefix}.{}", 2 * k)).collect();
        let mut m: Vec<(&str, String)> = vec![
            ("format", ACTOR_FORMAT.into()),
            ("format_version", ACTOR_FORMAT_VERSION.to_string()),
            ("layers", layers.join(",")),
            ("obs_dim", self.obs_dim.to_string()),
            ("act_dim", self.act_dim.to_string()),
            ("hidden", self.hidden.to_string()),
            ("depth", self.depth.to_string()),
            ("activation", activation.as_str().into()),
            ("reed_version", env!("CARGO_PKG_VERSION").into()),
        ];
        match self.kind {
            ActorKind::Sac { log_std_bounds: (lo, hi) } => m.extend([
                ("architecture", SAC_ARCHITECTURE.into()),
                ("output", "mean,log_std".into()),
                ("log_std", "lo + (hi - lo) * (tanh(log_std) + 1) / 2, (lo, hi) = log_std_bounds".into()),
                (LOG_STD_BOUNDS_KEY, format!("{lo},{hi}")),
                ("action", "tanh(mean)".into()),
                ("action_sampled", "tanh(mean + exp(log_std) * eps)".into()),
                ("obs_norm", "none".into()),
            ]),
            ActorKind::Ppo { obs_norm } => {
                m.extend([
                    ("architecture", PPO_ARCHITECTURE.into()),
                    ("output", "mean".into()),
                    ("log_std", "the tensor log_std (state-independent)".into()),
                    ("action", "clip(mean, -1, 1)".into()),
                    ("action_sampled", "clip(mean + exp(log_std) * eps, -1, 1)".into()),
                ]);
                if obs_norm {
                    m.extend([
                        (
                            "obs_norm",
                            "clip((obs - obs_norm.mean) / sqrt(obs_norm.var + obs_norm_eps), -obs_norm_clip, obs_norm_clip)"
                                .into(),
                        ),
                        ("obs_norm_eps", format!("{OBS_NORM_EPS:e}")),
                        ("obs_norm_clip", OBS_NORM_CLIP.to_string()),
                    ]);
                } else {
                    m.push(("obs_norm", "none".into()));
                }
            }
        }
        if let Some(t) = &self.task {
            m.push(("task", t.clone()));
        }
        if let Some(c) = &self.reed_commit {
            m.push(("reed_commit", c.clone()));
        }
        m.into_iter().map(|(k, v)| (k.to_string(), v)).collect()
    }
}

/// A header number that must be finite and positive.
fn positive(meta: &BTreeMap<String, String>, key: &'static str) -> Result<Option<f32>, PolicyError> {
    let Some(text) = meta.get(key) else { return Ok(None) };
    match text.trim().parse::<f32>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(Some(v)),
        _ => Err(PolicyError::Header { key, value: text.clone(), why: "it must be a finite number above 0".into() }),
    }
}

/// A format-1 header checked against the tensors it came with: a file whose description and
/// weights disagree is refused, not half-believed.
fn check_header(meta: &BTreeMap<String, String>, p: &Policy) -> Result<(), PolicyError> {
    let Some(version) = meta.get("format_version") else { return Ok(()) };
    let header = |key: &'static str, why: String| PolicyError::Header {
        key,
        value: meta.get(key).cloned().unwrap_or_default(),
        why,
    };
    match version.trim().parse::<u32>() {
        Ok(v) if (1..=ACTOR_FORMAT_VERSION).contains(&v) => {}
        Ok(v) if v > ACTOR_FORMAT_VERSION => {
            return Err(header(
                "format_version",
                format!("this reed reads format {ACTOR_FORMAT_VERSION} and older: the file is from a later reed"),
            ));
        }
        _ => return Err(header("format_version", "it must be a whole number from 1".into())),
    }
    if meta.get("format").map(String::as_str) != Some(ACTOR_FORMAT) {
        return Err(header("format", format!("a reed actor's is {ACTOR_FORMAT:?}")));
    }
    let arch = if p.is_ppo() { PPO_ARCHITECTURE } else { SAC_ARCHITECTURE };
    if meta.get("architecture").map(String::as_str) != Some(arch) {
        return Err(header("architecture", format!("the tensors are a {arch}")));
    }
    let depth = p.layers.len() - 1;
    let mut sizes = vec![("obs_dim", p.obs_dim()), ("act_dim", p.act_dim()), ("depth", depth)];
    if depth > 0 {
        sizes.push(("hidden", p.layers[0].output));
    }
    for (key, want) in sizes {
        if meta.get(key).and_then(|v| v.trim().parse::<usize>().ok()) != Some(want) {
            return Err(header(key, format!("the tensors have {want}")));
        }
    }
    let normalises = meta.get("obs_norm").is_some_and(|v| v != "none");
    if normalises != p.obs_norm.is_some() {
        let has = if p.obs_norm.is_some() { "have" } else { "have no" };
        return Err(header("obs_norm", format!("the tensors {has} obs_norm.mean and obs_norm.var")));
    }
    Ok(())
}

impl Policy {
    /// Reads a SAC actor (`trunk.{0,2,4,...}`, its log-std clamp from the header) or a PPO
    /// policy (`pi.{0,2,...}`, `log_std`, and `obs_norm.mean`/`obs_norm.var` when it
    /// normalises observations) from safetensors bytes.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Policy, PolicyError> {
        let (_, header) =
            safetensors::SafeTensors::read_metadata(bytes).map_err(|e| PolicyError::Format(e.to_string()))?;
        let metadata: BTreeMap<String, String> = header.metadata().clone().unwrap_or_default().into_iter().collect();
        let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| PolicyError::Format(e.to_string()))?;
        let policy = if st.tensor("pi.0.weight").is_ok() {
            let layers = read_layers(&st, "pi")?;
            let (od, ad) = (layers[0].input, layers.last().expect("non-empty").output);
            let log_std = vector(&st, "log_std", ad)?;
            let obs_norm = match st.tensor("obs_norm.mean") {
                Err(_) => None,
                Ok(_) => {
                    let mean = vector(&st, "obs_norm.mean", od)?;
                    let var = vector(&st, "obs_norm.var", od)?;
                    let eps = positive(&metadata, "obs_norm_eps")?.unwrap_or(OBS_NORM_EPS);
                    let clip = positive(&metadata, "obs_norm_clip")?.unwrap_or(OBS_NORM_CLIP);
                    let inv_std = var.iter().map(|v| 1.0 / (v + eps).sqrt()).collect();
                    Some(ObsNorm { mean, inv_std, clip })
                }
            };
            Policy { layers, tanh_hidden: true, head: Head::ClippedGaussian { log_std }, obs_norm, metadata }
        } else {
            let layers = read_layers(&st, "trunk")?;
            let l = layers.last().expect("non-empty");
            if l.output % 2 != 0 {
                return Err(PolicyError::Shape {
                    name: format!("trunk.{}.weight", 2 * (layers.len() - 1)),
                    got: vec![l.output, l.input],
                    want: "an even output (mean and log-std)".into(),
                });
            }
            let log_std_bounds = log_std_bounds(&metadata)?;
            Policy { layers, tanh_hidden: false, head: Head::TanhGaussian { log_std_bounds }, obs_norm: None, metadata }
        };
        check_header(&policy.metadata, &policy)?;
        Ok(policy)
    }

    /// The header's `__metadata__` (see [`ActorHeader`]; empty for a file without one).
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    /// The linear layers in order, input first.
    pub fn layers(&self) -> impl ExactSizeIterator<Item = LayerView<'_>> {
        self.layers.iter().map(|l| LayerView { weight: &l.w, bias: &l.b, input: l.input, output: l.output })
    }

    /// Between hidden layers.
    pub fn hidden_activation(&self) -> Activation {
        if self.tanh_hidden { Activation::Tanh } else { Activation::Relu }
    }

    /// The observation normaliser, where the policy has one (PPO's `normalize_obs`).
    pub fn obs_norm(&self) -> Option<ObsNormView<'_>> {
        self.obs_norm.as_ref().map(|n| ObsNormView { mean: &n.mean, inv_std: &n.inv_std, clip: n.clip })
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
                    *x = ((*x - m) * s).clamp(-norm.clip, norm.clip);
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A SAC actor `obs → hidden → 2·act` (depth 1) as safetensors, with `meta`.
    fn sac_file(obs: usize, hidden: usize, act: usize, meta: Option<HashMap<String, String>>) -> Vec<u8> {
        let shapes = [
            ("trunk.0.weight", vec![hidden, obs]),
            ("trunk.0.bias", vec![hidden]),
            ("trunk.2.weight", vec![2 * act, hidden]),
            ("trunk.2.bias", vec![2 * act]),
        ];
        let data: Vec<(String, Vec<usize>, Vec<u8>)> = shapes
            .iter()
            .map(|(n, s)| {
                let len: usize = s.iter().product();
                let bytes = (0..len).flat_map(|i| ((i as f32 * 0.37).sin() * 0.5).to_le_bytes()).collect();
                (n.to_string(), s.clone(), bytes)
            })
            .collect();
        let views: Vec<(String, safetensors::tensor::TensorView)> = data
            .iter()
            .map(|(n, s, b)| {
                (n.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b).unwrap())
            })
            .collect();
        safetensors::serialize(views, meta).unwrap()
    }

    fn header(obs: usize, hidden: usize, act: usize) -> ActorHeader {
        ActorHeader {
            kind: ActorKind::Sac { log_std_bounds: (-4.0, 1.5) },
            obs_dim: obs,
            act_dim: act,
            hidden,
            depth: 1,
            task: Some("walker-walk".into()),
            reed_commit: Some("abc".into()),
        }
    }

    #[test]
    fn a_described_actor_loads_and_keeps_its_header() {
        let meta = header(5, 7, 2).to_metadata();
        assert_eq!(meta["layers"], "trunk.0,trunk.2");
        assert_eq!(meta["action"], "tanh(mean)");
        let p = Policy::from_safetensors(&sac_file(5, 7, 2, Some(meta.clone()))).unwrap();
        assert_eq!((p.obs_dim(), p.act_dim(), p.layers().len()), (5, 2, 2));
        assert_eq!(p.hidden_activation(), Activation::Relu);
        assert_eq!(p.metadata().get("task").map(String::as_str), Some("walker-walk"));
        assert_eq!(p.metadata().len(), meta.len());
        let Head::TanhGaussian { log_std_bounds } = p.head else { panic!("a SAC head") };
        assert_eq!(log_std_bounds, (-4.0, 1.5), "the bounds from the header, not the default");
    }

    #[test]
    fn an_old_actor_without_a_header_still_loads() {
        let p = Policy::from_safetensors(&sac_file(5, 7, 2, None)).unwrap();
        assert!(p.metadata().is_empty());
        let mut a = [0.0; 2];
        p.act(&[0.1; 5], None, &mut a).unwrap();
        assert!(a.iter().all(|x| x.is_finite() && x.abs() <= 1.0));
    }

    #[test]
    fn a_header_that_disagrees_with_the_tensors_is_refused() {
        let cases: [(&str, &str, &str); 5] = [
            ("obs_dim", "6", "the tensors have 5"),
            ("hidden", "8", "the tensors have 7"),
            ("architecture", PPO_ARCHITECTURE, "sac_tanh_gaussian_mlp"),
            ("format_version", "2", "a later reed"),
            ("format", "something else", "reed actor"),
        ];
        for (key, value, says) in cases {
            let mut meta = header(5, 7, 2).to_metadata();
            meta.insert(key.into(), value.into());
            let e = Policy::from_safetensors(&sac_file(5, 7, 2, Some(meta))).unwrap_err();
            assert!(matches!(&e, PolicyError::Header { key: k, .. } if *k == key), "{key}: {e}");
            assert!(e.to_string().contains(says), "{key}: {e}");
        }
    }
}
