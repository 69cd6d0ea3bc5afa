//! REED's SPR step on the CPU without libtorch: the forward pass, the backward pass and the
//! optimiser step of the stacked SPR networks of `reed.rs`, written out for this one network
//! shape over an f32 GEMM (`blas.rs`: libtorch's MKL, else `matrixmultiply`).
//!
//! Why: at REED's batch sizes (12 rows a member for walker and cheetah) a step is ~150
//! libtorch ops of a few microseconds of arithmetic each, and libtorch's dispatch and autograd
//! bookkeeping cost several times the arithmetic (`reed-bench reed-update`: 2.3 ms a step at
//! batch 1, 2.8 ms at batch 12). Here a step is ~20 GEMM calls and a few loops. The numbers
//! are the same function as `Reed::loss` and `Optim` compute (`learner/tests/reed_cpu.rs`
//! checks the loss, every gradient and a step against libtorch's), summed in another order.
//!
//! Per member m (weights `W[m]` are `[out, in]` row-major, as libtorch stores them):
//!   z_s = lrelu(s W_se^T + b_se), z_a = lrelu(a W_ae^T + b_ae), z = [z_s, z_a]
//!   z ← lrelu(z W_l^T + b_l) for each trunk layer l
//!   ŷ = head(proj(pred(z))),  y = proj(lrelu(s′ W_se^T + b_se))   (y: no gradient)
//!   L = Σ_m objective(ŷ_m, y_m)

use reed_common::config::SprHeads;

use super::{Reed, SprObjective, SprOptimizer};
use crate::blas::{gemm, leaky_relu, leaky_relu_back};
use crate::optim::{AdamStep, sgd_update};

const BN_EPS: f32 = 1e-5;

/// One stacked parameter: the E members' values, gradients and Adam moments.
struct Param {
    name: String,
    size: Vec<i64>,
    per_member: usize,
    data: Vec<f32>,
    grad: Vec<f32>,
    m: Vec<f32>,
    v: Vec<f32>,
}

/// A linear layer's parameters (indices into `params`) and shape.
#[derive(Clone, Copy)]
struct Lin {
    w: usize,
    b: Option<usize>,
    inp: usize,
    out: usize,
}

#[derive(Clone, Copy)]
enum Head {
    Linear(Lin),
    Bottleneck { l0: Lin, gamma: usize, beta: usize, l3: Lin },
    None,
}

/// What a member's forward pass keeps for its backward pass.
#[derive(Default)]
struct Acts {
    hs: Vec<f32>,
    ha: Vec<f32>,
    /// Input of each trunk layer (z0 = [z_s, z_a], then each layer's output), and the
    /// pre-activations of each.
    z: Vec<Vec<f32>>,
    h: Vec<Vec<f32>>,
    g: Vec<f32>,
    p: Vec<f32>,
    // The bottleneck head: pre-BN, normalised, 1/σ, post-ReLU.
    u: Vec<f32>,
    n: Vec<f32>,
    inv_std: Vec<f32>,
    r: Vec<f32>,
    y_hat: Vec<f32>,
    y: Vec<f32>,
    ts: Vec<f32>,
}

/// The SPR networks of a [`Reed`] as flat buffers, trained here and written back.
pub struct CpuSpr {
    e: usize,
    objective: SprObjective,
    optimizer: SprOptimizer,
    lr: f64,
    /// Adam's steps taken (a fresh optimiser per round).
    t: i64,
    params: Vec<Param>,
    se: Lin,
    ae: Lin,
    trunk: Vec<Lin>,
    pred: Lin,
    proj: Lin,
    head: Head,
    acts: Acts,
}

impl CpuSpr {
    /// The nets' current weights, with a fresh optimiser.
    pub fn load(reed: &Reed) -> CpuSpr {
        let vars = reed.vs.variables();
        let mut names: Vec<&String> = vars.keys().collect();
        names.sort();
        let e = reed.nets.members as usize;
        let params: Vec<Param> = names
            .iter()
            .map(|name| {
                let t = &vars[*name];
                let data = Vec::<f32>::try_from(
                    t.to_device(tch::Device::Cpu).to_kind(tch::Kind::Float).contiguous().view([-1]),
                )
                .expect("f32 parameters");
                let n = data.len();
                Param {
                    name: name.to_string(),
                    size: t.size(),
                    per_member: n / e,
                    data,
                    grad: vec![0.0; n],
                    m: vec![0.0; n],
                    v: vec![0.0; n],
                }
            })
            .collect();
        let find = |n: &str| params.iter().position(|p| p.name == n).unwrap_or_else(|| panic!("no SPR parameter {n}"));
        let lin = |prefix: &str, bias: bool| {
            let w = find(&format!("{prefix}.weight"));
            let (out, inp) = (params[w].size[1] as usize, params[w].size[2] as usize);
            Lin { w, b: bias.then(|| find(&format!("{prefix}.bias"))), inp, out }
        };
        let cfg = &reed.cfg;
        let head = match (cfg.heads, cfg.objective) {
            (SprHeads::Paper, _) => Head::Linear(lin("consistency_predictor", true)),
            (SprHeads::Official, SprObjective::Contrastive { .. }) => Head::None,
            (SprHeads::Official, SprObjective::SimSiam) => Head::Bottleneck {
                l0: lin("consistency_predictor.0", false),
                gamma: find("consistency_predictor.1.weight"),
                beta: find("consistency_predictor.1.bias"),
                l3: lin("consistency_predictor.3", true),
            },
        };
        let layers = (0..).take_while(|i| params.iter().any(|p| p.name == format!("trunk.{i}.weight"))).count();
        CpuSpr {
            e,
            objective: cfg.objective,
            optimizer: cfg.optimizer,
            lr: cfg.lr,
            t: 0,
            se: lin("state_encoder", true),
            ae: lin("action_encoder", true),
            trunk: (0..layers).map(|i| lin(&format!("trunk.{i}"), true)).collect(),
            pred: lin("next_state_predictor", true),
            proj: lin("next_state_projector", true),
            head,
            params,
            acts: Acts::default(),
        }
    }

    /// Writes the weights back into the nets.
    pub fn store(&self, reed: &Reed) {
        let vars = reed.vs.variables();
        tch::no_grad(|| {
            for p in &self.params {
                let t = &vars[&p.name];
                let src =
                    tch::Tensor::from_slice(&p.data).view(p.size.as_slice()).to_device(t.device()).to_kind(t.kind());
                t.shallow_clone().copy_(&src);
            }
        });
    }

    /// The gradient of the last [`CpuSpr::loss_and_grads`] for parameter `name`.
    pub fn grad(&self, name: &str) -> &[f32] {
        &self.params.iter().find(|p| p.name == name).expect("a parameter").grad
    }

    fn w(&self, l: Lin, m: usize) -> &[f32] {
        let p = &self.params[l.w];
        &p.data[m * p.per_member..(m + 1) * p.per_member]
    }

    /// h (b × out) = x W_m^T + b_m.
    fn linear(&self, l: Lin, m: usize, x: &[f32], b: usize, h: &mut Vec<f32>) {
        h.resize(b * l.out, 0.0);
        gemm(b, l.inp, l.out, x, false, self.w(l, m), true, 0.0, h);
        if let Some(bi) = l.b {
            let p = &self.params[bi];
            let bias = &p.data[m * p.per_member..(m + 1) * p.per_member];
            for row in h.chunks_mut(l.out) {
                row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
            }
        }
    }

    /// Member m's gradients of layer l from dh (b × out) and its input x; returns dx if asked.
    fn linear_back(&mut self, l: Lin, m: usize, x: &[f32], dh: &[f32], b: usize, want_dx: bool) -> Vec<f32> {
        {
            let p = &mut self.params[l.w];
            let pm = p.per_member;
            gemm(l.out, b, l.inp, dh, true, x, false, 0.0, &mut p.grad[m * pm..(m + 1) * pm]);
        }
        if let Some(bi) = l.b {
            let p = &mut self.params[bi];
            let pm = p.per_member;
            let g = &mut p.grad[m * pm..(m + 1) * pm];
            g.iter_mut().for_each(|v| *v = 0.0);
            for row in dh.chunks(l.out) {
                g.iter_mut().zip(row).for_each(|(g, d)| *g += d);
            }
        }
        if !want_dx {
            return Vec::new();
        }
        let mut dx = vec![0.0; b * l.inp];
        gemm(b, l.out, l.inp, dh, false, self.w(l, m), false, 0.0, &mut dx);
        dx
    }

    /// The loss of every member on its own rows (member-major `[E, b, ·]` slices), summed, with
    /// every parameter's gradient filled.
    pub fn loss_and_grads(&mut self, s: &[f32], a: &[f32], s2: &[f32], b: usize) -> f64 {
        let (od, ad) = (self.se.inp, self.ae.inp);
        let mut total = 0.0;
        for m in 0..self.e {
            let (sm, am, s2m) =
                (&s[m * b * od..(m + 1) * b * od], &a[m * b * ad..(m + 1) * b * ad], &s2[m * b * od..(m + 1) * b * od]);
            let mut acts = std::mem::take(&mut self.acts);
            self.forward(m, sm, am, s2m, b, &mut acts);
            let (loss, dy) = match self.objective {
                SprObjective::SimSiam => negative_cosine(&acts.y_hat, &acts.y, b),
                SprObjective::Contrastive { temperature } => nt_xent(&acts.y_hat, &acts.y, b, temperature),
            };
            total += loss;
            self.backward(m, sm, am, b, &acts, dy);
            self.acts = acts;
        }
        total
    }

    fn forward(&self, m: usize, s: &[f32], a: &[f32], s2: &[f32], b: usize, x: &mut Acts) {
        self.linear(self.se, m, s, b, &mut x.hs);
        self.linear(self.ae, m, a, b, &mut x.ha);
        let (es, ea) = (self.se.out, self.ae.out);
        x.z.resize(self.trunk.len() + 1, Vec::new());
        x.h.resize(self.trunk.len(), Vec::new());
        let z0 = &mut x.z[0];
        z0.clear();
        for i in 0..b {
            z0.extend_from_slice(&x.hs[i * es..(i + 1) * es]);
            z0.extend_from_slice(&x.ha[i * ea..(i + 1) * ea]);
        }
        leaky_relu(z0);
        for (k, &l) in self.trunk.iter().enumerate() {
            let mut h = std::mem::take(&mut x.h[k]);
            self.linear(l, m, &x.z[k], b, &mut h);
            let mut z = std::mem::take(&mut x.z[k + 1]);
            z.clear();
            z.extend_from_slice(&h);
            leaky_relu(&mut z);
            x.h[k] = h;
            x.z[k + 1] = z;
        }
        self.linear(self.pred, m, &x.z[self.trunk.len()], b, &mut x.g);
        self.linear(self.proj, m, &x.g, b, &mut x.p);
        match &self.head {
            Head::Linear(l) => self.linear(*l, m, &x.p, b, &mut x.y_hat),
            Head::None => x.y_hat.clone_from(&x.p),
            Head::Bottleneck { l0, gamma, beta, l3 } => {
                self.linear(*l0, m, &x.p, b, &mut x.u);
                let hd = l0.out;
                let (gp, bp) = (&self.params[*gamma], &self.params[*beta]);
                let (g, be) = (&gp.data[m * hd..(m + 1) * hd], &bp.data[m * hd..(m + 1) * hd]);
                x.n.resize(b * hd, 0.0);
                x.inv_std.resize(hd, 0.0);
                x.r.resize(b * hd, 0.0);
                for j in 0..hd {
                    let mean = (0..b).map(|i| x.u[i * hd + j]).sum::<f32>() / b as f32;
                    let var = (0..b).map(|i| (x.u[i * hd + j] - mean).powi(2)).sum::<f32>() / b as f32;
                    let inv = 1.0 / (var + BN_EPS).sqrt();
                    x.inv_std[j] = inv;
                    for i in 0..b {
                        let n = (x.u[i * hd + j] - mean) * inv;
                        x.n[i * hd + j] = n;
                        x.r[i * hd + j] = (n * g[j] + be[j]).max(0.0);
                    }
                }
                self.linear(*l3, m, &x.r, b, &mut x.y_hat);
            }
        }
        // The target, y = proj(lrelu(s′ W_se^T + b_se)), takes no gradient.
        self.linear(self.se, m, s2, b, &mut x.ts);
        leaky_relu(&mut x.ts);
        self.linear(self.proj, m, &x.ts, b, &mut x.y);
    }

    fn backward(&mut self, m: usize, s: &[f32], a: &[f32], b: usize, x: &Acts, dy: Vec<f32>) {
        let dp = match self.head {
            Head::Linear(l) => self.linear_back(l, m, &x.p, &dy, b, true),
            Head::None => dy,
            Head::Bottleneck { l0, gamma, beta, l3 } => {
                let mut dr = self.linear_back(l3, m, &x.r, &dy, b, true);
                let hd = l0.out;
                let g: Vec<f32> = self.params[gamma].data[m * hd..(m + 1) * hd].to_vec();
                let be: Vec<f32> = self.params[beta].data[m * hd..(m + 1) * hd].to_vec();
                // Through the ReLU: v = n γ + β.
                for i in 0..b {
                    for j in 0..hd {
                        if x.n[i * hd + j] * g[j] + be[j] <= 0.0 {
                            dr[i * hd + j] = 0.0;
                        }
                    }
                }
                let mut du = vec![0.0; b * hd];
                for j in 0..hd {
                    let (mut dg, mut db, mut mean_dn, mut mean_dn_n) = (0.0f32, 0.0f32, 0.0f32, 0.0f32);
                    for i in 0..b {
                        let (dv, n) = (dr[i * hd + j], x.n[i * hd + j]);
                        dg += dv * n;
                        db += dv;
                        mean_dn += dv * g[j];
                        mean_dn_n += dv * g[j] * n;
                    }
                    self.params[gamma].grad[m * hd + j] = dg;
                    self.params[beta].grad[m * hd + j] = db;
                    mean_dn /= b as f32;
                    mean_dn_n /= b as f32;
                    for i in 0..b {
                        let n = x.n[i * hd + j];
                        du[i * hd + j] = x.inv_std[j] * (dr[i * hd + j] * g[j] - mean_dn - n * mean_dn_n);
                    }
                }
                self.linear_back(l0, m, &x.p, &du, b, true)
            }
        };
        let dg = self.linear_back(self.proj, m, &x.g, &dp, b, true);
        let top = self.trunk.len();
        let mut dz = self.linear_back(self.pred, m, &x.z[top], &dg, b, true);
        for k in (0..top).rev() {
            leaky_relu_back(&mut dz, &x.h[k]);
            dz = self.linear_back(self.trunk[k], m, &x.z[k], &dz, b, true);
        }
        // dz is d z0 = [d z_s, d z_a] before their LeakyReLUs.
        let (es, ea) = (self.se.out, self.ae.out);
        let (mut dhs, mut dha) = (Vec::with_capacity(b * es), Vec::with_capacity(b * ea));
        for row in dz.chunks(es + ea) {
            dhs.extend_from_slice(&row[..es]);
            dha.extend_from_slice(&row[es..]);
        }
        leaky_relu_back(&mut dhs, &x.hs);
        leaky_relu_back(&mut dha, &x.ha);
        self.linear_back(self.se, m, s, &dhs, b, false);
        self.linear_back(self.ae, m, a, &dha, b, false);
    }

    /// One optimiser step on the gradients (SGD, or Adam as `Optim` computes it).
    fn apply(&mut self) {
        self.t += 1;
        match self.optimizer {
            SprOptimizer::Sgd => self.params.iter_mut().for_each(|p| sgd_update(&mut p.data, &p.grad, self.lr)),
            SprOptimizer::Adam => {
                // `Reed::optimizer`'s Adam: betas (0.9, 0.999), ε 1e-8.
                let adam = AdamStep::new(self.lr, (0.9, 0.999), 1e-8, self.t);
                self.params.iter_mut().for_each(|p| adam.update(&mut p.data, &p.grad, &mut p.m, &mut p.v));
            }
        }
    }

    /// One step: the members' summed loss on their own rows, then the optimiser. Returns the
    /// mean loss per member.
    pub fn step(&mut self, s: &[f32], a: &[f32], s2: &[f32], b: usize) -> f64 {
        let loss = self.loss_and_grads(s, a, s2, b);
        self.apply();
        loss / self.e as f64
    }
}

/// −mean_i cos(ŷ_i, y_i) over b rows of width d, and its gradient in ŷ.
fn negative_cosine(y_hat: &[f32], y: &[f32], b: usize) -> (f64, Vec<f32>) {
    let d = y_hat.len() / b;
    let mut grad = vec![0.0; y_hat.len()];
    let mut loss = 0.0f64;
    for i in 0..b {
        let (p, z) = (&y_hat[i * d..(i + 1) * d], &y[i * d..(i + 1) * d]);
        let dot: f32 = p.iter().zip(z).map(|(a, b)| a * b).sum();
        let (np, nz) = (p.iter().map(|v| v * v).sum::<f32>().sqrt(), z.iter().map(|v| v * v).sum::<f32>().sqrt());
        let denom = (np * nz).max(1e-8);
        let cos = dot / denom;
        loss -= cos as f64;
        let np2 = (np * np).max(1e-16);
        for k in 0..d {
            grad[i * d + k] = -(z[k] / denom - cos * p[k] / np2) / b as f32;
        }
    }
    (loss / b as f64, grad)
}

/// NT-Xent over the 2b normalised rows of [ŷ; y] (the positive of row i its partner), the mean
/// over rows, and its gradient in ŷ (y is a constant).
fn nt_xent(y_hat: &[f32], y: &[f32], b: usize, temperature: f64) -> (f64, Vec<f32>) {
    let d = y_hat.len() / b;
    let n = 2 * b;
    let tau = temperature as f32;
    let mut z = Vec::with_capacity(n * d);
    let mut norms = Vec::with_capacity(n);
    for row in y_hat.chunks(d).chain(y.chunks(d)) {
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-8);
        norms.push(norm);
        z.extend(row.iter().map(|v| v / norm));
    }
    let mut sim = vec![0.0f32; n * n];
    gemm(n, d, n, &z, false, &z, true, 0.0, &mut sim);
    // G = dL/dS: (softmax − one-hot(partner)) / n on each row, 0 on the diagonal.
    let mut loss = 0.0f64;
    for r in 0..n {
        let row = &mut sim[r * n..(r + 1) * n];
        let partner = if r < b { r + b } else { r - b };
        let max =
            row.iter().enumerate().filter(|(c, _)| *c != r).map(|(_, v)| v / tau).fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0.0f32;
        for (c, v) in row.iter_mut().enumerate() {
            *v = if c == r { 0.0 } else { (*v / tau - max).exp() };
            sum += *v;
        }
        loss -= ((row[partner] / sum) as f64).ln();
        for (c, v) in row.iter_mut().enumerate() {
            *v = (*v / sum - if c == partner { 1.0 } else { 0.0 }) / n as f32;
        }
    }
    // dL/dz = (G + Gᵀ) z / τ, needed for the ŷ rows only.
    let mut gsym = vec![0.0f32; b * n];
    for r in 0..b {
        for c in 0..n {
            gsym[r * n + c] = (sim[r * n + c] + sim[c * n + r]) / tau;
        }
    }
    let mut dz = vec![0.0f32; b * d];
    gemm(b, n, d, &gsym, false, &z, false, 0.0, &mut dz);
    // Through the normalisation: dŷ = (dz − z (z·dz)) / |ŷ|.
    let mut grad = vec![0.0f32; b * d];
    for i in 0..b {
        let zi = &z[i * d..(i + 1) * d];
        let dzi = &dz[i * d..(i + 1) * d];
        let dot: f32 = zi.iter().zip(dzi).map(|(a, b)| a * b).sum();
        for k in 0..d {
            grad[i * d + k] = (dzi[k] - zi[k] * dot) / norms[i];
        }
    }
    (loss / n as f64, grad)
}
