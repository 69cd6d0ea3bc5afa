//! The networks of SAC as B-Pref's `pytorch_sac` builds them, on libtorch through tch.
//!
//! Parameter names follow PyTorch's own (`trunk.0.weight`, `Q1.2.bias`, ...) so weights move
//! between reed and the Python reference unchanged.

use std::f64::consts::LN_2;

use reed_common::config::Precision;
use tch::nn::{self, Init, LinearConfig, Module};
use tch::{Kind, Tensor};

/// How a linear layer's parameters start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinearInit {
    /// B-Pref's `utils.weight_init`: orthogonal weights, zero bias (SAC actor and critics).
    Orthogonal,
    /// PyTorch's `nn.Linear` default: weight and bias ~ U(−1/√fan_in, 1/√fan_in). (tch's own
    /// default Kaiming-uniform is √6 ≈ 2.45× wider.)
    TorchDefault,
}

pub fn linear(p: nn::Path, input: i64, output: i64, init: LinearInit) -> nn::Linear {
    let cfg = match init {
        LinearInit::Orthogonal => {
            LinearConfig { ws_init: Init::Orthogonal { gain: 1.0 }, bs_init: Some(Init::Const(0.0)), bias: true }
        }
        LinearInit::TorchDefault => {
            let b = 1.0 / (input as f64).sqrt();
            LinearConfig {
                ws_init: Init::Uniform { lo: -b, up: b },
                bs_init: Some(Init::Uniform { lo: -b, up: b }),
                bias: true,
            }
        }
    };
    nn::linear(p, input, output, cfg)
}

/// B-Pref's `utils.mlp`: `hidden_depth` hidden layers of `hidden` units with ReLU, then a linear
/// output. Layer k is named `2k`, as in PyTorch's `nn.Sequential` (ReLUs take the odd indices).
#[derive(Debug)]
pub struct Mlp {
    layers: Vec<nn::Linear>,
    precision: Precision,
}

impl Mlp {
    pub fn new(
        p: &nn::Path,
        input: i64,
        hidden: i64,
        output: i64,
        hidden_depth: usize,
        init: LinearInit,
        precision: Precision,
    ) -> Mlp {
        let mut dims = vec![input];
        dims.extend(std::iter::repeat_n(hidden, hidden_depth));
        dims.push(output);
        let layers =
            dims.windows(2).enumerate().map(|(k, d)| linear(p / (2 * k).to_string(), d[0], d[1], init)).collect();
        Mlp { layers, precision }
    }

    fn layer(&self, l: &nn::Linear, x: &Tensor) -> Tensor {
        match self.precision {
            Precision::F32 => l.forward(x),
            // Weights stay f32 (and so do their gradients and Adam's moments); only the
            // product runs in bfloat16.
            Precision::Bf16Matmul => {
                let y = x.to_kind(Kind::BFloat16).matmul(&l.ws.to_kind(Kind::BFloat16).tr()).to_kind(x.kind());
                match &l.bs {
                    Some(b) => y + b,
                    None => y,
                }
            }
        }
    }
}

impl Module for Mlp {
    fn forward(&self, x: &Tensor) -> Tensor {
        let mut h = self.layer(&self.layers[0], x);
        for l in &self.layers[1..] {
            h = self.layer(l, &h.relu());
        }
        h
    }
}

/// `DiagGaussianActor`: a tanh-squashed diagonal Gaussian whose log-std is squashed into
/// `log_std_bounds` (−5, 2 in B-Pref).
#[derive(Debug)]
pub struct Actor {
    trunk: Mlp,
    log_std_bounds: (f64, f64),
}

/// An action drawn from the actor, with its log-probability under the squashed Gaussian.
pub struct ActionSample {
    pub action: Tensor,
    /// `[batch, 1]`: Σ over action dimensions.
    pub log_prob: Tensor,
}

impl Actor {
    pub fn new(
        p: &nn::Path,
        obs_dim: i64,
        act_dim: i64,
        hidden: i64,
        depth: usize,
        log_std_bounds: (f64, f64),
    ) -> Actor {
        Self::with_precision(p, obs_dim, act_dim, hidden, depth, log_std_bounds, Precision::F32)
    }

    pub fn with_precision(
        p: &nn::Path,
        obs_dim: i64,
        act_dim: i64,
        hidden: i64,
        depth: usize,
        log_std_bounds: (f64, f64),
        precision: Precision,
    ) -> Actor {
        let trunk = Mlp::new(&(p / "trunk"), obs_dim, hidden, 2 * act_dim, depth, LinearInit::Orthogonal, precision);
        Actor { trunk, log_std_bounds }
    }

    /// The pre-squash Gaussian: mean and log-std, `[batch, act_dim]` each.
    pub fn gaussian(&self, obs: &Tensor) -> (Tensor, Tensor) {
        let out = self.trunk.forward(obs).chunk(2, -1);
        let (lo, hi) = self.log_std_bounds;
        let log_std = (out[1].tanh() + 1.0) * (0.5 * (hi - lo)) + lo;
        (out[0].shallow_clone(), log_std)
    }

    /// The deterministic action used for evaluation: tanh of the mean.
    pub fn mean_action(&self, obs: &Tensor) -> Tensor {
        self.gaussian(obs).0.tanh()
    }

    /// A reparameterised sample `tanh(μ + σ·ε)` for the given standard-normal `noise` ε.
    /// `log_prob` is `Normal(μ, σ).log_prob(x) − log|d tanh(x)/dx|` with PyTorch's stable form
    /// `2·(ln 2 − x − softplus(−2x))`, summed over dimensions.
    pub fn sample_with_noise(&self, obs: &Tensor, noise: &Tensor) -> ActionSample {
        let (mu, log_std) = self.gaussian(obs);
        let x = &mu + log_std.exp() * noise;
        let normal_lp = -(noise * noise) * 0.5 - &log_std - 0.5 * (2.0 * std::f64::consts::PI).ln();
        let log_det = ((-&x * 2.0).softplus() + &x - LN_2) * -2.0;
        let log_prob = (normal_lp - log_det).sum_dim_intlist(-1, true, None);
        ActionSample { action: x.tanh(), log_prob }
    }

    /// `dist.rsample()` alone, for acting: [`Actor::sample`]'s action by the same ops on the
    /// same draw, with one trunk pass where `sample` makes two (one for the noise's shape) and
    /// without the log-probability's dozen ops, which an env step never reads.
    pub fn sample_action(&self, obs: &Tensor) -> Tensor {
        let (mu, log_std) = self.gaussian(obs);
        let noise = mu.randn_like();
        (&mu + log_std.exp() * noise).tanh()
    }

    /// `dist.rsample()` with its log-probability.
    pub fn sample(&self, obs: &Tensor) -> ActionSample {
        let (mu, _) = self.gaussian(obs);
        self.sample_with_noise(obs, &mu.randn_like())
    }
}

/// `DoubleQCritic`: two independent Q networks on concat(obs, action).
#[derive(Debug)]
pub struct DoubleQ {
    q1: Mlp,
    q2: Mlp,
}

impl DoubleQ {
    pub fn new(p: &nn::Path, obs_dim: i64, act_dim: i64, hidden: i64, depth: usize, precision: Precision) -> DoubleQ {
        let input = obs_dim + act_dim;
        DoubleQ {
            q1: Mlp::new(&(p / "Q1"), input, hidden, 1, depth, LinearInit::Orthogonal, precision),
            q2: Mlp::new(&(p / "Q2"), input, hidden, 1, depth, LinearInit::Orthogonal, precision),
        }
    }

    pub fn forward(&self, obs: &Tensor, action: &Tensor) -> (Tensor, Tensor) {
        let x = Tensor::cat(&[obs, action], -1);
        (self.q1.forward(&x), self.q2.forward(&x))
    }
}

/// `target ← τ·source + (1 − τ)·target` for every parameter, matched by name.
pub fn soft_update(source: &nn::VarStore, target: &mut nn::VarStore, tau: f64) {
    let src = source.variables();
    tch::no_grad(|| {
        for (name, mut t) in target.variables() {
            let s = &src[&name];
            t.copy_(&(s * tau + &t * (1.0 - tau)));
        }
    });
}

/// Every parameter of `vs` as safetensors bytes (f32, names sorted), the format actors load.
pub fn to_safetensors(vs: &nn::VarStore) -> Result<Vec<u8>, safetensors::SafeTensorError> {
    tensors_to_safetensors(vs.variables().into_iter().collect(), None)
}

/// Named tensors as safetensors bytes (f32, names sorted), with the header's `__metadata__`.
///
/// The header is written here rather than by `safetensors::serialize`, which writes the
/// metadata in its `HashMap`'s order — random per map — so two runs of one seed would write
/// different bytes. Here every key is sorted: the same tensors and metadata, the same file.
pub fn tensors_to_safetensors(
    mut vars: Vec<(String, Tensor)>,
    metadata: Option<std::collections::HashMap<String, String>>,
) -> Result<Vec<u8>, safetensors::SafeTensorError> {
    use std::collections::BTreeMap;
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let mut header: BTreeMap<String, serde_json::Value> = BTreeMap::new();
    let mut body: Vec<u8> = Vec::new();
    for (name, t) in &vars {
        let t = t.to_kind(Kind::Float).to_device(tch::Device::Cpu).contiguous();
        let shape: Vec<usize> = t.size().iter().map(|&d| d as usize).collect();
        let values: Vec<f32> = Vec::try_from(t.flatten(0, -1)).expect("f32 tensor");
        let start = body.len();
        body.extend(values.iter().flat_map(|v| v.to_le_bytes()));
        let info = serde_json::json!({ "dtype": "F32", "shape": shape, "data_offsets": [start, body.len()] });
        if header.insert(name.clone(), info).is_some() {
            return Err(safetensors::SafeTensorError::InvalidOffset(format!("{name}: named twice")));
        }
    }
    if let Some(m) = metadata {
        let sorted: BTreeMap<String, String> = m.into_iter().collect();
        header.insert("__metadata__".into(), serde_json::to_value(sorted).map_err(safetensors::SafeTensorError::from)?);
    }
    let mut head = serde_json::to_vec(&header).map_err(safetensors::SafeTensorError::from)?;
    // safetensors pads the header with spaces to a multiple of 8, so the data stays aligned.
    head.resize(head.len().next_multiple_of(8), b' ');
    let mut out = Vec::with_capacity(8 + head.len() + body.len());
    out.extend_from_slice(&(head.len() as u64).to_le_bytes());
    out.extend_from_slice(&head);
    out.extend_from_slice(&body);
    Ok(out)
}

/// Why safetensors bytes do not load into a network.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    #[error("not safetensors: {0}")]
    Format(#[from] safetensors::SafeTensorError),
    #[error("{given} tensors given, the network has {network}")]
    Count { given: usize, network: usize },
    #[error("missing tensor '{0}'")]
    Missing(String),
    #[error("'{name}': {dtype:?} {shape:?}, want F32 {want:?}")]
    Shape { name: String, dtype: safetensors::Dtype, shape: Vec<usize>, want: Vec<usize> },
}

/// Loads safetensors bytes written by [`to_safetensors`] (or by PyTorch) into `vs`.
pub fn load_safetensors(vs: &mut nn::VarStore, bytes: &[u8]) -> Result<(), WeightsError> {
    let st = safetensors::SafeTensors::deserialize(bytes)?;
    let vars = vs.variables();
    if st.len() != vars.len() {
        return Err(WeightsError::Count { given: st.len(), network: vars.len() });
    }
    tch::no_grad(|| {
        for (name, mut var) in vars {
            let view = st.tensor(&name).map_err(|_| WeightsError::Missing(name.clone()))?;
            let want: Vec<usize> = var.size().iter().map(|&d| d as usize).collect();
            if view.shape() != want.as_slice() || view.dtype() != safetensors::Dtype::F32 {
                let (dtype, shape) = (view.dtype(), view.shape().to_vec());
                return Err(WeightsError::Shape { name, dtype, shape, want });
            }
            let values: Vec<f32> =
                view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            let shape: Vec<i64> = want.iter().map(|&d| d as i64).collect();
            var.copy_(&Tensor::from_slice(&values).view(shape.as_slice()).to_kind(var.kind()).to_device(var.device()));
        }
        Ok(())
    })
}
