//! A task file: a TOML spec beside an MJCF model, read and checked against the compiled model.
//!
//! Every name the spec gives is looked up in the model when the spec is read; a name the model
//! lacks, a range that is empty or not a number, a sensor of the wrong size — each is refused
//! with the spec's line and the names the model does have (`TaskFileError`). What survives is
//! a [`TaskSpec`] of ids and addresses, which the env reads each step without a lookup.

use std::path::{Path, PathBuf};

use mujoco_rs::mujoco_c::mjtObj;
use serde::Deserialize;
use toml::Spanned;

use crate::kinematics::Camera;
use crate::physics::Physics;
use crate::rewards::{DEFAULT_VALUE_AT_MARGIN, Sigmoid};

/// Why a task file was refused: the file, the line (when the mistake has one) and what is
/// wrong, naming what the model has instead.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}{}: {message}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
pub struct TaskFileError {
    pub path: PathBuf,
    pub line: Option<usize>,
    pub message: String,
}

/// The largest spec or model file read (a task file is hostile until checked).
const MAX_FILE_BYTES: u64 = 64 << 20;
/// The longest episode a task file may ask for (a day of control at 100 Hz is far beyond).
const MAX_EPISODE_LEN: i64 = 1_000_000;
/// The most physics steps per action.
const MAX_SUBSTEPS: i64 = 1000;

// ---------------------------------------------------------------------------------------------
// The file as written

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SpecToml {
    name: Spanned<String>,
    /// Required, but for an `[external]` task (where it is only what the page draws).
    #[serde(default)]
    model: Option<Spanned<String>>,
    instruction: Spanned<String>,
    episode_len: Spanned<i64>,
    #[serde(default)]
    substeps: Option<Spanned<i64>>,
    #[serde(default)]
    observation: Option<Spanned<Vec<Spanned<ObsToml>>>>,
    #[serde(default)]
    external: Option<Spanned<ExternalToml>>,
    #[serde(default)]
    reset: Option<ResetToml>,
    #[serde(default)]
    camera: Option<Spanned<CameraToml>>,
    #[serde(default)]
    reward: Option<Spanned<RewardToml>>,
    #[serde(default)]
    bounds: Option<BoundsToml>,
}

/// One `[[observation]]` piece: exactly one of these, a list of names.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ObsToml {
    qpos: Option<Vec<Spanned<String>>>,
    qvel: Option<Vec<Spanned<String>>>,
    sensor: Option<Vec<Spanned<String>>>,
    body_pos: Option<Vec<Spanned<String>>>,
    site_pos: Option<Vec<Spanned<String>>>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct ResetToml {
    keyframe: Option<Spanned<String>>,
    randomize: Option<Vec<Spanned<String>>>,
    qpos_noise: Option<Spanned<f64>>,
    qvel_noise: Option<Spanned<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraToml {
    distance: Spanned<f64>,
    #[serde(default = "default_azimuth")]
    azimuth: Spanned<f64>,
    #[serde(default = "default_elevation")]
    elevation: Spanned<f64>,
    #[serde(default = "default_fovy")]
    fovy: Spanned<f64>,
    #[serde(default)]
    planar: bool,
    follow: Option<Spanned<String>>,
    target: Option<Spanned<[f64; 3]>>,
}

fn default_azimuth() -> Spanned<f64> {
    Spanned::new(0..0, 90.0)
}
fn default_elevation() -> Spanned<f64> {
    Spanned::new(0..0, -20.0)
}
fn default_fovy() -> Spanned<f64> {
    Spanned::new(0..0, 45.0)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RewardToml {
    #[serde(default)]
    combine: Option<Spanned<String>>,
    terms: Vec<Spanned<TermToml>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TermToml {
    sensor: Option<Spanned<String>>,
    index: Option<Spanned<i64>>,
    #[serde(default)]
    norm: bool,
    distance: Option<Spanned<[String; 2]>>,
    qpos: Option<Spanned<String>>,
    qvel: Option<Spanned<String>>,
    position: Option<Spanned<String>>,
    axis: Option<Spanned<String>>,
    bounds: Spanned<[f64; 2]>,
    #[serde(default)]
    margin: Option<Spanned<f64>>,
    #[serde(default)]
    sigmoid: Option<Spanned<String>>,
    #[serde(default)]
    value_at_margin: Option<Spanned<f64>>,
    #[serde(default)]
    weight: Option<Spanned<f64>>,
}

/// A task another program steps (a Gymnasium env through `examples/gym_actor.py`): its sizes
/// and reward range as the learner must know them before any actor joins.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ExternalToml {
    env: Spanned<String>,
    obs_dim: Spanned<i64>,
    act_dim: Spanned<i64>,
    reward: Spanned<[f64; 2]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BoundsToml {
    obs_abs: Option<Spanned<f64>>,
    qpos_abs: Option<Spanned<f64>>,
}

// ---------------------------------------------------------------------------------------------
// The spec as checked

/// A piece of the observation, resolved to where its values are.
#[derive(Debug, Clone, PartialEq)]
pub enum ObsSource {
    /// `qpos[range]` (a joint's positions: 7 free, 4 ball, 1 hinge or slide).
    Qpos(std::ops::Range<usize>),
    /// `qvel[range]` (6, 3 or 1).
    Qvel(std::ops::Range<usize>),
    /// `sensordata[range]`.
    Sensor(std::ops::Range<usize>),
    /// A body's world position.
    BodyPos(usize),
    /// A site's world position.
    SitePos(usize),
}

impl ObsSource {
    pub fn len(&self) -> usize {
        match self {
            ObsSource::Qpos(r) | ObsSource::Qvel(r) | ObsSource::Sensor(r) => r.len(),
            ObsSource::BodyPos(_) | ObsSource::SitePos(_) => 3,
        }
    }
}

/// A point in the world a reward reads: a site's or a body's position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Point {
    Site(usize),
    Body(usize),
}

/// The scalar a reward term measures.
#[derive(Debug, Clone, PartialEq)]
pub enum Quantity {
    /// One value of a sensor.
    Sensor(usize),
    /// The Euclidean norm of a sensor's values.
    SensorNorm(std::ops::Range<usize>),
    /// The distance between two points.
    Distance(Point, Point),
    Qpos(usize),
    Qvel(usize),
    /// One coordinate (0 x, 1 y, 2 z) of a point.
    Position(Point, usize),
}

/// dm_control's `rewards.tolerance(quantity, bounds, margin, sigmoid, value_at_margin)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Term {
    pub quantity: Quantity,
    pub bounds: (f64, f64),
    pub margin: f64,
    pub sigmoid: Sigmoid,
    pub value_at_margin: f64,
    pub weight: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Combine {
    /// Π termᵢ, in [0, 1] (how the suite combines its terms: walker's upright × move).
    Product,
    /// Σ wᵢ·termᵢ.
    Sum,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Reward {
    pub combine: Combine,
    pub terms: Vec<Term>,
}

impl Reward {
    /// The range a step's reward lies in.
    pub fn range(&self) -> (f64, f64) {
        match self.combine {
            Combine::Product => (0.0, 1.0),
            Combine::Sum => {
                self.terms.iter().fold((0.0, 0.0), |(lo, hi), t| (lo + t.weight.min(0.0), hi + t.weight.max(0.0)))
            }
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Reset {
    /// The keyframe an episode starts from (`None`: the model's `qpos0`).
    pub keyframe: Option<usize>,
    /// Joints drawn as dm_control's `randomize_limited_and_rotational_joints` draws them.
    pub randomize: Vec<usize>,
    /// Uniform ±noise added to every `qpos` and `qvel` (Gymnasium's `reset_noise_scale`).
    pub qpos_noise: f64,
    pub qvel_noise: f64,
}

/// A task stepped by another program (`[external]`): what reed cannot read off a model.
#[derive(Debug, Clone, PartialEq)]
pub struct External {
    /// The outside actor's name for it (a Gymnasium id).
    pub env: String,
    pub act_dim: usize,
    /// The range of a step's reward (the env's own).
    pub reward: (f64, f64),
}

/// A task file, checked against its compiled model.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskSpec {
    /// The spec's own path, and its model's (resolved against the spec's directory; `None`
    /// for an external task without one).
    pub path: PathBuf,
    pub model_path: Option<PathBuf>,
    pub name: String,
    pub instruction: String,
    pub episode_len: usize,
    pub substeps: usize,
    pub observation: Vec<ObsSource>,
    pub obs_dim: usize,
    pub reset: Reset,
    pub camera: Camera,
    /// The body the camera follows (`None`: `camera.fixed_target`).
    pub follow_body: Option<usize>,
    pub reward: Option<Reward>,
    /// Stepped by another program: its sizes and reward range (the observation above is
    /// empty, and `obs_dim` is the external one).
    pub external: Option<External>,
    pub obs_abs: f64,
    pub qpos_abs: f64,
    /// sha256 of the spec's bytes then the model's, hex: two hosts with the same digest step
    /// the same task.
    pub digest: String,
}

/// Reads a whole file, bounded; the error says which file and why.
fn read_bounded(path: &Path) -> std::io::Result<Vec<u8>> {
    use std::io::Read;
    let named = |e: std::io::Error| std::io::Error::new(e.kind(), format!("cannot read {}: {e}", path.display()));
    let f = std::fs::File::open(path).map_err(named)?;
    let mut bytes = Vec::new();
    f.take(MAX_FILE_BYTES + 1).read_to_end(&mut bytes).map_err(named)?;
    if bytes.len() as u64 > MAX_FILE_BYTES {
        return Err(std::io::Error::other(format!("{} is larger than {} MB", path.display(), MAX_FILE_BYTES >> 20)));
    }
    Ok(bytes)
}

/// Names, at most 20 of them, for a message.
fn listing(names: &[String]) -> String {
    if names.is_empty() {
        return "none".into();
    }
    let mut s = names.iter().take(20).map(|n| format!("'{n}'")).collect::<Vec<_>>().join(", ");
    if names.len() > 20 {
        s.push_str(&format!(", … ({} in all)", names.len()));
    }
    s
}

/// The spec's text, to name the line of a byte span in an error.
#[derive(Clone, Copy)]
struct Source<'a> {
    path: &'a Path,
    text: &'a str,
}

impl Source<'_> {
    /// The error for a span of the spec (a default's empty span names no line).
    fn err(&self, span: std::ops::Range<usize>, message: impl Into<String>) -> TaskFileError {
        let line = (span != (0..0)).then(|| self.text[..span.start.min(self.text.len())].matches('\n').count() + 1);
        TaskFileError { path: self.path.to_path_buf(), line, message: message.into() }
    }

    /// An error of the whole file.
    fn whole(&self, message: impl Into<String>) -> TaskFileError {
        TaskFileError { path: self.path.to_path_buf(), line: None, message: message.into() }
    }
}

/// Checks a spec against its model.
struct Checker<'a> {
    src: Source<'a>,
    physics: &'a Physics,
}

impl Checker<'_> {
    fn err(&self, span: std::ops::Range<usize>, message: impl Into<String>) -> TaskFileError {
        self.src.err(span, message)
    }

    fn id(&self, kind: mjtObj, what: &str, name: &Spanned<String>) -> Result<usize, TaskFileError> {
        self.physics.name_to_id(kind, name.get_ref()).ok_or_else(|| {
            self.err(
                name.span(),
                format!(
                    "the model has no {what} named '{}' (its {what}s: {})",
                    name.get_ref(),
                    listing(&self.physics.names(kind))
                ),
            )
        })
    }

    /// A site by name, else a body.
    fn point(&self, name: &str, span: std::ops::Range<usize>) -> Result<Point, TaskFileError> {
        if let Some(s) = self.physics.name_to_id(mjtObj::mjOBJ_SITE, name) {
            return Ok(Point::Site(s));
        }
        if let Some(b) = self.physics.name_to_id(mjtObj::mjOBJ_BODY, name) {
            return Ok(Point::Body(b));
        }
        Err(self.err(
            span,
            format!(
                "the model has no site or body named '{name}' (its sites: {}; its bodies: {})",
                listing(&self.physics.names(mjtObj::mjOBJ_SITE)),
                listing(&self.physics.names(mjtObj::mjOBJ_BODY))
            ),
        ))
    }

    /// A joint's `qpos` and `qvel` ranges.
    fn joint(
        &self,
        name: &Spanned<String>,
    ) -> Result<(usize, std::ops::Range<usize>, std::ops::Range<usize>), TaskFileError> {
        let j = self.id(mjtObj::mjOBJ_JOINT, "joint", name)?;
        let (nq, nv) = match self.physics.jnt_type()[j] {
            0 => (7, 6),
            1 => (4, 3),
            _ => (1, 1),
        };
        let (qa, va) = (self.physics.jnt_qposadr()[j] as usize, self.physics.jnt_dofadr()[j] as usize);
        Ok((j, qa..qa + nq, va..va + nv))
    }

    fn one_dof(&self, name: &Spanned<String>) -> Result<(usize, usize), TaskFileError> {
        let (_, q, v) = self.joint(name)?;
        if q.len() != 1 {
            return Err(self.err(
                name.span(),
                format!(
                    "joint '{}' is a free or ball joint: a reward term reads one value (a hinge or a slide)",
                    name.get_ref()
                ),
            ));
        }
        Ok((q.start, v.start))
    }

    fn finite(&self, v: &Spanned<f64>, what: &str) -> Result<f64, TaskFileError> {
        let x = *v.get_ref();
        if !x.is_finite() {
            return Err(self.err(v.span(), format!("{what} is {x}, not a finite number")));
        }
        Ok(x)
    }

    fn observation(&self, pieces: &Spanned<Vec<Spanned<ObsToml>>>) -> Result<Vec<ObsSource>, TaskFileError> {
        if pieces.get_ref().is_empty() {
            return Err(self.err(pieces.span(), "the observation has no pieces: give at least one [[observation]]"));
        }
        let mut out = Vec::new();
        for piece in pieces.get_ref() {
            let o = piece.get_ref();
            let given = [&o.qpos, &o.qvel, &o.sensor, &o.body_pos, &o.site_pos].iter().filter(|x| x.is_some()).count();
            if given != 1 {
                return Err(self.err(
                    piece.span(),
                    format!(
                        "an [[observation]] piece names exactly one of qpos, qvel, sensor, body_pos, site_pos (this one names {given})"
                    ),
                ));
            }
            if let Some(joints) = &o.qpos {
                for j in joints {
                    out.push(ObsSource::Qpos(self.joint(j)?.1));
                }
            }
            if let Some(joints) = &o.qvel {
                for j in joints {
                    out.push(ObsSource::Qvel(self.joint(j)?.2));
                }
            }
            if let Some(sensors) = &o.sensor {
                for s in sensors {
                    out.push(ObsSource::Sensor(self.physics.sensor_span(self.id(
                        mjtObj::mjOBJ_SENSOR,
                        "sensor",
                        s,
                    )?)));
                }
            }
            if let Some(bodies) = &o.body_pos {
                for b in bodies {
                    out.push(ObsSource::BodyPos(self.id(mjtObj::mjOBJ_BODY, "body", b)?));
                }
            }
            if let Some(sites) = &o.site_pos {
                for s in sites {
                    out.push(ObsSource::SitePos(self.id(mjtObj::mjOBJ_SITE, "site", s)?));
                }
            }
        }
        Ok(out)
    }

    fn reset(&self, r: Option<&ResetToml>) -> Result<Reset, TaskFileError> {
        let Some(r) = r else {
            return Ok(Reset { keyframe: None, randomize: Vec::new(), qpos_noise: 0.0, qvel_noise: 0.0 });
        };
        let keyframe = r.keyframe.as_ref().map(|k| self.id(mjtObj::mjOBJ_KEY, "keyframe", k)).transpose()?;
        let randomize =
            r.randomize.iter().flatten().map(|j| self.joint(j).map(|(id, _, _)| id)).collect::<Result<Vec<_>, _>>()?;
        let noise = |v: &Option<Spanned<f64>>, what: &str| -> Result<f64, TaskFileError> {
            let Some(v) = v else { return Ok(0.0) };
            let x = self.finite(v, what)?;
            if x < 0.0 {
                return Err(self.err(v.span(), format!("{what} is {x}: a noise scale is at least 0")));
            }
            Ok(x)
        };
        Ok(Reset {
            keyframe,
            randomize,
            qpos_noise: noise(&r.qpos_noise, "qpos_noise")?,
            qvel_noise: noise(&r.qvel_noise, "qvel_noise")?,
        })
    }

    fn camera(&self, c: Option<&Spanned<CameraToml>>) -> Result<(Camera, Option<usize>), TaskFileError> {
        let Some(c) = c else { return Ok((default_camera(), None)) };
        let ct = c.get_ref();
        let distance = self.finite(&ct.distance, "camera distance")?;
        if distance <= 0.0 {
            return Err(self.err(ct.distance.span(), format!("camera distance is {distance}: it must be above 0")));
        }
        let fovy = self.finite(&ct.fovy, "camera fovy")?;
        if !(1.0..=170.0).contains(&fovy) {
            return Err(self.err(ct.fovy.span(), format!("camera fovy is {fovy}°: give 1–170")));
        }
        let (follow, fixed_target) = match (&ct.follow, &ct.target) {
            (Some(_), Some(_)) => {
                return Err(self.err(c.span(), "the camera follows a body or looks at a fixed target, not both"));
            }
            (Some(b), None) => (Some(self.id(mjtObj::mjOBJ_BODY, "body", b)?), None),
            (None, Some(t)) => {
                if t.get_ref().iter().any(|x| !x.is_finite()) {
                    return Err(self.err(t.span(), "camera target must be three finite numbers"));
                }
                (None, Some(*t.get_ref()))
            }
            (None, None) => (None, Some([0.0; 3])),
        };
        let camera = Camera {
            distance,
            azimuth: self.finite(&ct.azimuth, "camera azimuth")?,
            elevation: self.finite(&ct.elevation, "camera elevation")?,
            fovy,
            planar: ct.planar,
            fixed_target,
        };
        Ok((camera, follow))
    }

    /// What a reward term measures: exactly one quantity, resolved in the model.
    fn quantity(&self, t: &Spanned<TermToml>) -> Result<Quantity, TaskFileError> {
        let tt = t.get_ref();
        let given =
            [tt.sensor.is_some(), tt.distance.is_some(), tt.qpos.is_some(), tt.qvel.is_some(), tt.position.is_some()]
                .iter()
                .filter(|x| **x)
                .count();
        if given != 1 {
            return Err(self.err(
                t.span(),
                format!("a reward term measures exactly one of sensor, distance, qpos, qvel, position (this one names {given})"),
            ));
        }
        let quantity = if let Some(s) = &tt.sensor {
            let span = self.physics.sensor_span(self.id(mjtObj::mjOBJ_SENSOR, "sensor", s)?);
            match (&tt.index, tt.norm) {
                (Some(_), true) => return Err(self.err(t.span(), "give a sensor's index or norm = true, not both")),
                (Some(i), false) => {
                    let k = *i.get_ref();
                    if k < 0 || k as usize >= span.len() {
                        return Err(self
                            .err(i.span(), format!("index {k}: sensor '{}' has {} values", s.get_ref(), span.len())));
                    }
                    Quantity::Sensor(span.start + k as usize)
                }
                (None, true) => Quantity::SensorNorm(span),
                (None, false) if span.len() == 1 => Quantity::Sensor(span.start),
                (None, false) => {
                    return Err(self.err(
                        s.span(),
                        format!("sensor '{}' has {} values: give index = i, or norm = true", s.get_ref(), span.len()),
                    ));
                }
            }
        } else if let Some(d) = &tt.distance {
            let [a, b] = d.get_ref();
            Quantity::Distance(self.point(a, d.span())?, self.point(b, d.span())?)
        } else if let Some(j) = &tt.qpos {
            Quantity::Qpos(self.one_dof(j)?.0)
        } else if let Some(j) = &tt.qvel {
            Quantity::Qvel(self.one_dof(j)?.1)
        } else {
            let p = tt.position.as_ref().expect("one quantity is given");
            let axis = match tt.axis.as_ref().map(|a| a.get_ref().as_str()) {
                Some("x") => 0,
                Some("y") => 1,
                Some("z") => 2,
                _ => return Err(self.err(t.span(), "a position term needs axis = \"x\", \"y\" or \"z\"")),
            };
            Quantity::Position(self.point(p.get_ref(), p.span())?, axis)
        };
        if tt.axis.is_some() && tt.position.is_none() {
            return Err(self.err(t.span(), "axis goes with position only"));
        }
        Ok(quantity)
    }

    /// A reward term: its quantity, then dm_control's `tolerance` parameters, checked.
    fn term(&self, t: &Spanned<TermToml>, combine: Combine) -> Result<Term, TaskFileError> {
        let quantity = self.quantity(t)?;
        let tt = t.get_ref();
        let [lo, hi] = *tt.bounds.get_ref();
        if lo.is_nan() || hi.is_nan() || lo > hi || lo == f64::INFINITY || hi == f64::NEG_INFINITY {
            return Err(
                self.err(tt.bounds.span(), format!("bounds [{lo}, {hi}]: want lower ≤ upper, numbers (±inf allowed)"))
            );
        }
        let margin = match &tt.margin {
            None => 0.0,
            Some(m) => {
                let x = self.finite(m, "margin")?;
                if x < 0.0 {
                    return Err(self.err(m.span(), format!("margin is {x}: it is at least 0")));
                }
                x
            }
        };
        let sigmoid = match &tt.sigmoid {
            None => Sigmoid::Gaussian,
            Some(s) => sigmoid_named(s.get_ref()).ok_or_else(|| {
                self.err(
                    s.span(),
                    format!(
                        "unknown sigmoid '{}' (dm_control's: gaussian, hyperbolic, long_tail, reciprocal, cosine, linear, quadratic, tanh_squared)",
                        s.get_ref()
                    ),
                )
            })?,
        };
        let value_at_margin = match &tt.value_at_margin {
            None => DEFAULT_VALUE_AT_MARGIN,
            Some(v) => {
                let x = self.finite(v, "value_at_margin")?;
                // dm_control's `_sigmoids`: 0 < value < 1, or 0 ≤ value < 1 for the sigmoids of
                // finite support (cosine, linear, quadratic).
                let finite_support = matches!(sigmoid, Sigmoid::Cosine | Sigmoid::Linear | Sigmoid::Quadratic);
                if !(x < 1.0 && (x > 0.0 || (finite_support && x == 0.0))) {
                    return Err(self.err(
                        v.span(),
                        format!("value_at_margin is {x}: want 0 < value < 1 (0 allowed for cosine, linear, quadratic)"),
                    ));
                }
                x
            }
        };
        let weight = match (&tt.weight, combine) {
            (None, _) => 1.0,
            (Some(w), Combine::Product) => {
                return Err(self.err(w.span(), "a weight needs combine = \"sum\" (a product's terms have none)"));
            }
            (Some(w), Combine::Sum) => self.finite(w, "weight")?,
        };
        Ok(Term { quantity, bounds: (lo, hi), margin, sigmoid, value_at_margin, weight })
    }

    fn reward(&self, r: Option<&Spanned<RewardToml>>) -> Result<Option<Reward>, TaskFileError> {
        let Some(r) = r else { return Ok(None) };
        let rt = r.get_ref();
        let combine = match rt.combine.as_ref().map(|c| c.get_ref().as_str()) {
            None | Some("product") => Combine::Product,
            Some("sum") => Combine::Sum,
            Some(other) => {
                return Err(self.err(
                    rt.combine.as_ref().expect("given").span(),
                    format!("combine = \"{other}\": give \"product\" or \"sum\""),
                ));
            }
        };
        if rt.terms.is_empty() {
            return Err(self.err(
                r.span(),
                "a [reward] has at least one [[reward.terms]] (leave [reward] out for a task only people label)",
            ));
        }
        let terms = rt.terms.iter().map(|t| self.term(t, combine)).collect::<Result<Vec<_>, _>>()?;
        Ok(Some(Reward { combine, terms }))
    }
}

/// No camera given: look at the world's origin from the side, as the suite's planar tasks are
/// seen.
fn default_camera() -> Camera {
    Camera { distance: 2.0, azimuth: 90.0, elevation: -20.0, fovy: 45.0, planar: false, fixed_target: Some([0.0; 3]) }
}

fn sigmoid_named(s: &str) -> Option<Sigmoid> {
    Some(match s {
        "gaussian" => Sigmoid::Gaussian,
        "hyperbolic" => Sigmoid::Hyperbolic,
        "long_tail" => Sigmoid::LongTail,
        "reciprocal" => Sigmoid::Reciprocal,
        "cosine" => Sigmoid::Cosine,
        "linear" => Sigmoid::Linear,
        "quadratic" => Sigmoid::Quadratic,
        "tanh_squared" => Sigmoid::TanhSquared,
        _ => return None,
    })
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// What every task file says, checked: the keys that need no model.
struct Header {
    name: String,
    instruction: String,
    episode_len: usize,
    substeps: usize,
    obs_abs: f64,
    qpos_abs: f64,
}

impl Header {
    fn check(src: Source, raw: &SpecToml) -> Result<Header, TaskFileError> {
        let name = raw.name.get_ref().trim().to_string();
        if name.is_empty() || name.len() > 64 || !name.chars().all(|ch| ch.is_ascii_alphanumeric() || "-_".contains(ch))
        {
            return Err(src.err(
                raw.name.span(),
                format!("name {:?}: give 1–64 letters, digits, '-' or '_'", raw.name.get_ref()),
            ));
        }
        let instruction = raw.instruction.get_ref().trim().to_string();
        if instruction.is_empty() || instruction.len() > 500 || instruction.chars().any(char::is_control) {
            return Err(src.err(
                raw.instruction.span(),
                "instruction: give one line (1–500 characters) that says what to prefer",
            ));
        }
        let episode_len = *raw.episode_len.get_ref();
        if !(1..=MAX_EPISODE_LEN).contains(&episode_len) {
            return Err(src.err(
                raw.episode_len.span(),
                format!("episode_len is {episode_len}: give 1–{MAX_EPISODE_LEN} control steps"),
            ));
        }
        let substeps = match &raw.substeps {
            None => 1,
            Some(s) if (1..=MAX_SUBSTEPS).contains(s.get_ref()) => *s.get_ref(),
            Some(s) => {
                return Err(src.err(
                    s.span(),
                    format!("substeps is {}: give 1–{MAX_SUBSTEPS} physics steps per action", s.get_ref()),
                ));
            }
        };
        let bound = |v: &Option<Spanned<f64>>, what: &str| -> Result<f64, TaskFileError> {
            let Some(v) = v else { return Ok(1e4) };
            let x = *v.get_ref();
            if !(x.is_finite() && x > 0.0) {
                return Err(src.err(v.span(), format!("{what} is {x}: give a finite number above 0")));
            }
            Ok(x)
        };
        let (obs_abs, qpos_abs) = match &raw.bounds {
            None => (1e4, 1e4),
            Some(b) => (bound(&b.obs_abs, "obs_abs")?, bound(&b.qpos_abs, "qpos_abs")?),
        };
        Ok(Header {
            name,
            instruction,
            episode_len: episode_len as usize,
            substeps: substeps as usize,
            obs_abs,
            qpos_abs,
        })
    }
}

/// What a spec says beyond its header: how the task is stepped and seen.
struct Body {
    observation: Vec<ObsSource>,
    obs_dim: usize,
    reset: Reset,
    camera: Camera,
    follow_body: Option<usize>,
    reward: Option<Reward>,
    external: Option<External>,
}

impl Body {
    /// An `[external]` task: its declared sizes and reward range; a model, if named, is only
    /// what the page draws (it must have the declared actuators).
    fn external(
        src: Source,
        raw: &SpecToml,
        ext: &Spanned<ExternalToml>,
        physics: Option<&Physics>,
    ) -> Result<Body, TaskFileError> {
        let e = ext.get_ref();
        for (given, key) in [
            (raw.observation.is_some(), "[[observation]]"),
            (raw.reward.is_some(), "[reward]"),
            (raw.reset.is_some(), "[reset]"),
        ] {
            if given {
                return Err(src.err(
                    ext.span(),
                    format!("an [external] task is stepped by its own actor: leave out {key} (its env has its own)"),
                ));
            }
        }
        let dim = |v: &Spanned<i64>, what: &str| -> Result<usize, TaskFileError> {
            match *v.get_ref() {
                d @ 1..=65536 => Ok(d as usize),
                d => Err(src.err(v.span(), format!("{what} is {d}: give 1–65536"))),
            }
        };
        let (obs_dim, act_dim) = (dim(&e.obs_dim, "obs_dim")?, dim(&e.act_dim, "act_dim")?);
        let [lo, hi] = *e.reward.get_ref();
        if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
            return Err(src.err(
                e.reward.span(),
                format!("reward [{lo}, {hi}]: give the range of a step's reward, finite, low ≤ high"),
            ));
        }
        let env = e.env.get_ref().trim().to_string();
        if env.is_empty() || env.len() > 200 || env.chars().any(char::is_control) {
            return Err(src.err(e.env.span(), "env: give the outside actor's name for the env (e.g. a Gymnasium id)"));
        }
        let (camera, follow_body) = match physics {
            Some(p) if p.nu() != act_dim => {
                let span = raw.model.as_ref().map_or(0..0, |m| m.span());
                return Err(
                    src.err(span, format!("the model has {} actuators, [external] act_dim is {act_dim}", p.nu()))
                );
            }
            Some(p) => Checker { src, physics: p }.camera(raw.camera.as_ref())?,
            None => (default_camera(), None),
        };
        let no_reset = Reset { keyframe: None, randomize: Vec::new(), qpos_noise: 0.0, qvel_noise: 0.0 };
        let external = Some(External { env, act_dim, reward: (lo, hi) });
        Ok(Body { observation: Vec::new(), obs_dim, reset: no_reset, camera, follow_body, reward: None, external })
    }

    /// A task reed steps: every name checked against the model, every actuator ranged.
    fn stepped(c: &Checker, raw: &SpecToml, model_span: std::ops::Range<usize>) -> Result<Body, TaskFileError> {
        let physics = c.physics;
        if physics.nu() == 0 {
            return Err(c.err(model_span, "the model has no actuators: a policy has nothing to act on"));
        }
        let (lo, hi) = physics.ctrl_range();
        for u in 0..physics.nu() {
            if !physics.ctrl_limited()[u] || lo[u] >= hi[u] || lo[u].is_nan() || hi[u].is_nan() {
                let names = physics.names(mjtObj::mjOBJ_ACTUATOR);
                let name = names.get(u).cloned().unwrap_or_else(|| format!("#{u}"));
                return Err(c.err(
                    model_span.clone(),
                    format!("actuator '{name}' has no ctrlrange (or an empty one): give it ctrlrange=\"lo hi\", which actions in [-1, 1] are scaled to"),
                ));
            }
        }
        let Some(pieces) = &raw.observation else {
            return Err(c.src.whole("the observation has no pieces: give at least one [[observation]]"));
        };
        let observation = c.observation(pieces)?;
        let (camera, follow_body) = c.camera(raw.camera.as_ref())?;
        Ok(Body {
            obs_dim: observation.iter().map(ObsSource::len).sum(),
            observation,
            reset: c.reset(raw.reset.as_ref())?,
            camera,
            follow_body,
            reward: c.reward(raw.reward.as_ref())?,
            external: None,
        })
    }
}

impl TaskSpec {
    /// Reads and checks the task file at `path` and compiles its model; returns both (no
    /// physics for an external task without a model).
    pub fn load(path: &Path) -> Result<(TaskSpec, Option<Physics>), TaskFileError> {
        use sha2::Digest;
        let whole = |message: String| TaskFileError { path: path.to_path_buf(), line: None, message };
        let bytes = read_bounded(path).map_err(|e| whole(e.to_string()))?;
        let text = std::str::from_utf8(&bytes).map_err(|e| whole(format!("not UTF-8: {e}")))?;
        let src = Source { path, text };
        let raw: SpecToml = toml::from_str(text).map_err(|e| src.err(e.span().unwrap_or(0..0), e.message()))?;
        // The digest covers the spec and its model: what two hosts compare.
        let mut digest = sha2::Sha256::new();
        digest.update(&bytes);
        let (model_path, physics) = match (&raw.model, &raw.external) {
            (None, None) => return Err(whole("missing field `model` (the MJCF file, relative to this spec)".into())),
            (None, Some(_)) => (None, None),
            (Some(m), _) => {
                let model_path = path.parent().unwrap_or(Path::new(".")).join(m.get_ref());
                let model_bytes = read_bounded(&model_path).map_err(|e| src.err(m.span(), format!("model: {e}")))?;
                digest.update(&model_bytes);
                let physics = Physics::from_xml_path(&model_path).map_err(|e| src.err(m.span(), e.to_string()))?;
                (Some(model_path), Some(physics))
            }
        };
        let header = Header::check(src, &raw)?;
        let body = match (&raw.external, &physics, &raw.model) {
            (Some(ext), _, _) => Body::external(src, &raw, ext, physics.as_ref())?,
            (None, Some(p), Some(m)) => Body::stepped(&Checker { src, physics: p }, &raw, m.span())?,
            (None, _, _) => unreachable!("a stepped task's model was compiled above"),
        };
        let spec = TaskSpec {
            path: path.to_path_buf(),
            model_path,
            name: header.name,
            instruction: header.instruction,
            episode_len: header.episode_len,
            substeps: header.substeps,
            observation: body.observation,
            obs_dim: body.obs_dim,
            reset: body.reset,
            camera: body.camera,
            follow_body: body.follow_body,
            reward: body.reward,
            external: body.external,
            obs_abs: header.obs_abs,
            qpos_abs: header.qpos_abs,
            digest: hex(&digest.finalize()),
        };
        Ok((spec, physics))
    }
}
