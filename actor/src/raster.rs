//! Episodes as pictures without a browser: `reed-actor eval --gif`. The canvas renderer the
//! labelling page and the HTML player share (`envs/src/render.js`) ported to a 2-D
//! rasteriser (tiny-skia): the same pinhole camera, the sky and the floor's checkerboard, each
//! shape (capsule and cylinder as thick lines with a highlight, sphere and ellipsoid as
//! radially shaded ellipses, box as its lit faces), drawn far to near. What `render.js` writes
//! as text (the episode's label) is left out: the rasteriser has no fonts. The progress bar
//! along the bottom is kept.
//!
//! The frames go to an animated GIF with one palette for the whole file (quantised from a
//! sample of its frames, so colours do not flicker from frame to frame); each frame after the
//! first holds only the rectangle that changed, its unchanged pixels transparent, and the
//! frame delays follow the episode's real time.

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use reed_envs::{Frame, Scene, Shape};
use tiny_skia::{
    Color, FillRule, GradientStop, LineCap, LinearGradient, Paint, PathBuilder, Pixmap, Point, RadialGradient, Rect,
    SpreadMode, Stroke, Transform,
};

type V3 = [f64; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn norm(a: V3) -> V3 {
    let n = dot(a, a).sqrt();
    let n = if n > 0.0 { n } else { 1.0 };
    [a[0] / n, a[1] / n, a[2] / n]
}
fn add_scaled(a: V3, v: V3, k: f64) -> V3 {
    [a[0] + v[0] * k, a[1] + v[1] * k, a[2] + v[2] * k]
}

/// The smallest and largest side of a picture, in pixels (a GIF's sides are 16-bit).
pub const MIN_SIDE: u32 = 16;
pub const MAX_SIDE: u32 = 4096;
/// The shortest frame a GIF shows as written: browsers show delays under 2 cs as 10 cs.
const MIN_DELAY_S: f64 = 0.02;
/// The most frames per second the default stride gives.
const DEFAULT_MAX_FPS: f64 = 25.0;
/// How long the last frame of each episode stays, before the next episode (or the loop).
const EPISODE_END_HOLD_S: f64 = 1.0;
/// Frames sampled for the palette.
const PALETTE_SAMPLES: usize = 16;
/// Palette entries for colours; the last of the 256 is the transparent index.
const COLOURS: usize = 255;
const TRANSPARENT: u8 = 255;

#[derive(Debug, thiserror::Error)]
pub enum RasterError {
    #[error("a picture of {width}x{height} pixels: each side must be in {MIN_SIDE}..={MAX_SIDE}")]
    Size { width: u32, height: u32 },
    #[error("`{0}` is not a size: write WIDTHxHEIGHT, e.g. 320x240")]
    SizeSyntax(String),
    #[error(
        "a stride of {stride} control steps at {fps:.1} steps/s is {:.1} ms a frame; a GIF shows frames of at least 20 ms: take a stride of {least} or more",
        1e3 * *stride as f64 / fps
    )]
    Stride { stride: usize, fps: f64, least: usize },
    #[error("--gif-seconds {0}: must be a positive number of seconds")]
    Seconds(f64),
    #[error("nothing to draw: {0}")]
    Empty(&'static str),
    #[error("a frame has {got} pose numbers; the scene's {geoms} geoms need {}", 12 * geoms)]
    Poses { got: usize, geoms: usize },
    #[error("writing {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("encoding the GIF {path}: {source}")]
    Encode { path: PathBuf, source: gif::EncodingError },
}

/// A picture's size, parsed from `WIDTHxHEIGHT`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Size {
    pub width: u32,
    pub height: u32,
}

impl Size {
    pub fn new(width: u32, height: u32) -> Result<Size, RasterError> {
        let ok = |s: u32| (MIN_SIDE..=MAX_SIDE).contains(&s);
        if ok(width) && ok(height) { Ok(Size { width, height }) } else { Err(RasterError::Size { width, height }) }
    }
}

impl std::str::FromStr for Size {
    type Err = RasterError;
    fn from_str(s: &str) -> Result<Size, RasterError> {
        let syntax = || RasterError::SizeSyntax(s.to_string());
        let (w, h) = s.trim().split_once(['x', 'X']).ok_or_else(syntax)?;
        Size::new(w.trim().parse().map_err(|_| syntax())?, h.trim().parse().map_err(|_| syntax())?)
    }
}

/// `render.js`'s camera: looking at `target` from `distance` at the scene camera's azimuth
/// and elevation, a pinhole of vertical field of view `fovy`.
struct Cam {
    eye: V3,
    f: V3,
    r: V3,
    u: V3,
    focal: f64,
    w: f64,
    h: f64,
    target: V3,
}

impl Cam {
    fn new(scene: &Scene, target: V3, w: f64, h: f64) -> Cam {
        let c = &scene.camera;
        let (az, el) = (c.azimuth.to_radians(), c.elevation.to_radians());
        let f = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
        let eye = add_scaled(target, f, -c.distance);
        let r = norm(cross(f, [0.0, 0.0, 1.0]));
        let u = cross(r, f);
        let focal = (h / 2.0) / (c.fovy.to_radians() / 2.0).tan();
        Cam { eye, f, r, u, focal, w, h, target }
    }

    /// Screen x, y (pixels, y down) and the depth along the view.
    fn project(&self, p: V3) -> [f64; 3] {
        let v = sub(p, self.eye);
        let z = dot(v, self.f);
        [self.w / 2.0 + self.focal * dot(v, self.r) / z, self.h / 2.0 - self.focal * dot(v, self.u) / z, z]
    }
}

/// Where the camera looks in a frame: the followed point (the torso), or the scene's fixed
/// target; a planar task's at height `planar_z` (the player's smoothed torso height).
pub fn camera_target(scene: &Scene, follow: V3, planar_z: f64) -> V3 {
    let t = scene.camera.fixed_target.unwrap_or(follow);
    if scene.camera.planar { [t[0], 0.0, planar_z] } else { t }
}

/// The player's camera height for a planar task: each frame's torso height averaged over a
/// second either side (a whole episode moves far; a jumpy camera would shake the picture).
pub fn smoothed_heights(follow: &[V3], fps: f64) -> Vec<f64> {
    let w = fps.round().max(0.0) as usize;
    let z: Vec<f64> = follow.iter().map(|f| f[2]).collect();
    (0..z.len())
        .map(|i| {
            let (lo, hi) = (i.saturating_sub(w), (i + w + 1).min(z.len()));
            z[lo..hi].iter().sum::<f64>() / (hi - lo) as f64
        })
        .collect()
}

/// `css(rgba, k)` of render.js: the colour brightened (or darkened) by `k`, clamped.
fn shade(rgba: [f32; 4], k: f64) -> Color {
    let c = |i: usize| (255.0 * (rgba[i] as f64 * k).min(1.0)).round().clamp(0.0, 255.0) as u8;
    let a = (255.0 * rgba[3].clamp(0.0, 1.0)).round() as u8;
    Color::from_rgba8(c(0), c(1), c(2), a)
}

fn hex(rgb: u32) -> Color {
    Color::from_rgba8((rgb >> 16) as u8, (rgb >> 8) as u8, rgb as u8, 255)
}

fn solid(c: Color) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color(c);
    p.anti_alias = true;
    p
}

fn polygon(pts: &[[f64; 3]]) -> Option<tiny_skia::Path> {
    let mut pb = PathBuilder::new();
    for (k, p) in pts.iter().enumerate() {
        if k == 0 { pb.move_to(p[0] as f32, p[1] as f32) } else { pb.line_to(p[0] as f32, p[1] as f32) }
    }
    pb.close();
    pb.finish()
}

/// Draws a [`Scene`]'s frames as `render.js` does.
pub struct Renderer<'a> {
    scene: &'a Scene,
    size: Size,
    plane: Option<usize>,
    light: V3,
}

impl<'a> Renderer<'a> {
    pub fn new(scene: &'a Scene, size: Size) -> Renderer<'a> {
        let plane = scene.geoms.iter().position(|g| g.shape == Shape::Plane);
        Renderer { scene, size, plane, light: norm([-0.3, -0.5, 0.8]) }
    }

    pub fn pixmap(&self) -> Pixmap {
        Pixmap::new(self.size.width, self.size.height).expect("the size is checked non-zero")
    }

    /// One frame into `pm` (of this renderer's size): camera at `target`, and the progress
    /// bar at `progress` (0..=1) of the episode.
    pub fn draw(&self, pm: &mut Pixmap, frame: &Frame, target: V3, progress: f64) -> Result<(), RasterError> {
        let geoms = &self.scene.geoms;
        if frame.poses.len() != 12 * geoms.len() {
            return Err(RasterError::Poses { got: frame.poses.len(), geoms: geoms.len() });
        }
        let (w, h) = (self.size.width as f64, self.size.height as f64);
        let cam = Cam::new(self.scene, target, w, h);
        let poses = &frame.poses;
        match self.plane {
            Some(p) => self.floor(pm, &cam, poses[12 * p + 2]),
            None => pm.fill(hex(0x26303d)),
        }
        struct Item {
            g: usize,
            center: V3,
            axes: [V3; 3],
            depth: f64,
        }
        let mut items = Vec::new();
        for (i, g) in geoms.iter().enumerate() {
            if g.shape == Shape::Plane {
                continue;
            }
            let o = 12 * i;
            let pos = [poses[o], poses[o + 1], poses[o + 2]];
            let m = &poses[o + 3..o + 12];
            // The geom's local axes in world coordinates: the rotation's columns.
            let axes: [V3; 3] = std::array::from_fn(|k| [m[k], m[3 + k], m[6 + k]]);
            let center: V3 = std::array::from_fn(|a| {
                pos[a] + m[3 * a] * g.offset[0] + m[3 * a + 1] * g.offset[1] + m[3 * a + 2] * g.offset[2]
            });
            let depth = cam.project(center)[2];
            if depth > 0.05 {
                items.push(Item { g: i, center, axes, depth });
            }
        }
        // Far to near (a painter's order, as the canvas draws).
        items.sort_by(|a, b| b.depth.total_cmp(&a.depth));
        for it in &items {
            self.geom(pm, &cam, it.g, it.center, &it.axes, it.depth);
        }
        let bar = (w * progress.clamp(0.0, 1.0)) as f32;
        if let Some(r) = Rect::from_xywh(0.0, (h - 4.0) as f32, bar, 4.0) {
            pm.fill_rect(r, &solid(Color::from_rgba8(255, 255, 255, 89)), Transform::identity(), None);
        }
        Ok(())
    }

    /// The sky, the floor to the horizon, and a checkerboard of 1 m squares around the target
    /// (dm_control's colours).
    fn floor(&self, pm: &mut Pixmap, cam: &Cam, z0: f64) {
        let (w, h) = (cam.w as f32, cam.h as f32);
        let sky = LinearGradient::new(
            Point::from_xy(0.0, 0.0),
            Point::from_xy(0.0, h),
            vec![GradientStop::new(0.0, hex(0x6699cc)), GradientStop::new(1.0, hex(0x1a2633))],
            SpreadMode::Pad,
            Transform::identity(),
        );
        let full = Rect::from_xywh(0.0, 0.0, w, h).expect("positive size");
        let mut paint = solid(hex(0x1a2633));
        if let Some(s) = sky {
            paint.shader = s;
        }
        pm.fill_rect(full, &paint, Transform::identity(), None);
        let hz = norm([cam.f[0], cam.f[1], 0.0]);
        let horizon = cam.h / 2.0 - cam.focal * dot(hz, cam.u) / dot(hz, cam.f);
        let top = horizon.max(0.0);
        if top.is_finite()
            && let Some(r) = Rect::from_xywh(0.0, top as f32, w, h - top as f32)
        {
            pm.fill_rect(r, &solid(hex(0x22405e)), Transform::identity(), None);
        }
        let (cx, cy, reach) = (cam.target[0].floor() as i64, cam.target[1].floor() as i64, 12i64);
        let (dark, light) = (solid(hex(0x1a3350)), solid(hex(0x2a4a6a)));
        for i in -reach..reach {
            for j in -reach..reach {
                let (x, y) = (cx + i, cy + j);
                let (xf, yf) = (x as f64, y as f64);
                let pts = [[xf, yf, z0], [xf + 1.0, yf, z0], [xf + 1.0, yf + 1.0, z0], [xf, yf + 1.0, z0]]
                    .map(|p| cam.project(p));
                if pts.iter().any(|p| p[2] < 0.1) {
                    continue;
                }
                if let Some(path) = polygon(&pts) {
                    let paint = if (x + y) & 1 != 0 { &dark } else { &light };
                    pm.fill_path(&path, paint, FillRule::Winding, Transform::identity(), None);
                }
            }
        }
    }

    fn geom(&self, pm: &mut Pixmap, cam: &Cam, gi: usize, center: V3, axes: &[V3; 3], depth: f64) {
        let g = &self.scene.geoms[gi];
        let s = g.size;
        let px = cam.focal / depth;
        let id = Transform::identity();
        match g.shape {
            Shape::Capsule | Shape::Cylinder => {
                let ax = axes[2];
                let a = cam.project(add_scaled(center, ax, s[1]));
                let b = cam.project(add_scaled(center, ax, -s[1]));
                let w = 2.0 * s[0] * px;
                let cap = if g.shape == Shape::Capsule { LineCap::Round } else { LineCap::Butt };
                let line = |dx: f64, dy: f64| {
                    let mut pb = PathBuilder::new();
                    pb.move_to((a[0] + dx) as f32, (a[1] + dy) as f32);
                    pb.line_to((b[0] + dx) as f32, (b[1] + dy) as f32);
                    pb.finish()
                };
                let stroke = |width: f64| Stroke { width: width as f32, line_cap: cap, ..Stroke::default() };
                if let Some(p) = line(0.0, 0.0) {
                    pm.stroke_path(&p, &solid(shade(g.rgba, 0.6)), &stroke(w), id, None);
                }
                // A highlight toward the light gives the tube its roundness.
                let d = -0.18 * w;
                if let Some(p) = line(d * 0.3, d) {
                    pm.stroke_path(&p, &solid(shade(g.rgba, 1.15)), &stroke(w * 0.45), id, None);
                }
            }
            Shape::Sphere | Shape::Ellipsoid => {
                let r = if g.shape == Shape::Sphere { [s[0]; 3] } else { s };
                // The screen ellipse of the unit sphere under A = J·R·diag(r), J the
                // projection's local Jacobian: its axes from the eigen-decomposition of A·Aᵀ.
                let ax: [V3; 3] = std::array::from_fn(|k| axes[k].map(|v| v * r[k]));
                let row0: V3 = std::array::from_fn(|k| px * dot(ax[k], cam.r));
                let row1: V3 = std::array::from_fn(|k| -px * dot(ax[k], cam.u));
                let (a, b, c) = (dot(row0, row0), dot(row0, row1), dot(row1, row1));
                let hh = (((a - c) / 2.0).powi(2) + b * b).sqrt();
                let l1 = ((a + c) / 2.0 + hh).max(0.0).sqrt();
                let l2 = ((a + c) / 2.0 - hh).max(0.0).sqrt();
                let ang = 0.5 * (2.0 * b).atan2(a - c);
                let p = cam.project(center);
                let grad = RadialGradient::new(
                    Point::from_xy((p[0] - l1 * 0.3) as f32, (p[1] - l2 * 0.4) as f32),
                    1.0,
                    Point::from_xy(p[0] as f32, p[1] as f32),
                    l1.max(l2) as f32,
                    vec![GradientStop::new(0.0, shade(g.rgba, 1.2)), GradientStop::new(1.0, shade(g.rgba, 0.55))],
                    SpreadMode::Pad,
                    id,
                );
                let mut paint = solid(shade(g.rgba, 0.85));
                if let Some(sh) = grad {
                    paint.shader = sh;
                }
                let (rx, ry) = (l1.max(0.5) as f32, l2.max(0.5) as f32);
                let oval = Rect::from_xywh(-rx, -ry, 2.0 * rx, 2.0 * ry).and_then(PathBuilder::from_oval);
                let at = Transform::from_rotate(ang.to_degrees() as f32).post_translate(p[0] as f32, p[1] as f32);
                // The path is moved, not the paint: the gradient stays in screen space.
                if let Some(path) = oval.and_then(|o| o.transform(at)) {
                    pm.fill_path(&path, &paint, FillRule::Winding, id, None);
                }
            }
            Shape::Box => {
                for k in 0..3 {
                    for sgn in [1.0, -1.0] {
                        let n = axes[k].map(|v| v * sgn);
                        let fc = add_scaled(center, n, s[k]);
                        if dot(n, sub(cam.eye, fc)) <= 0.0 {
                            continue;
                        }
                        let others: Vec<usize> = (0..3).filter(|&i| i != k).collect();
                        let (i1, i2) = (others[0], others[1]);
                        let corners = [[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]].map(|[p, q]| {
                            cam.project(add_scaled(add_scaled(fc, axes[i1], s[i1] * p), axes[i2], s[i2] * q))
                        });
                        let lit = 0.5 + 0.5 * dot(n, self.light).max(0.0);
                        if let Some(path) = polygon(&corners) {
                            pm.fill_path(&path, &solid(shade(g.rgba, lit)), FillRule::Winding, id, None);
                        }
                    }
                }
            }
            Shape::Plane => {}
        }
    }
}

/// What `--gif` draws: its size, every `stride`-th control step (default: the smallest
/// stride that gives at most 25 frames a second), the first `seconds` of each episode (default
/// all of it).
#[derive(Debug, Clone)]
pub struct GifOptions {
    pub size: Size,
    pub stride: Option<usize>,
    pub seconds: Option<f64>,
}

/// What was written.
#[derive(Debug, Clone)]
pub struct GifReport {
    pub frames: usize,
    pub bytes: u64,
    pub stride: usize,
    /// Frames a second, as shown.
    pub fps: f64,
    /// How long the GIF plays once through.
    pub seconds: f64,
    /// The time drawing, quantising and encoding took.
    pub render_s: f64,
}

/// Maps opaque RGB to the palette: each colour searched once (a table over all 2²⁴).
struct Quantiser {
    nq: color_quant::NeuQuant,
    table: Vec<u8>,
}

impl Quantiser {
    fn new(samples: &[u8]) -> Quantiser {
        Quantiser { nq: color_quant::NeuQuant::new(10, COLOURS, samples), table: vec![TRANSPARENT; 1 << 24] }
    }
    /// The GIF's global palette: the colours, then the transparent entry.
    fn palette(&self) -> Vec<u8> {
        let mut p = self.nq.color_map_rgb();
        p.resize(3 * 256, 0);
        p
    }
    /// `rgba`: a drawn pixmap's bytes (opaque: the sky covers it first).
    fn map(&mut self, rgba: &[u8], out: &mut Vec<u8>) {
        out.clear();
        for px in rgba.chunks_exact(4) {
            let key = (px[0] as usize) << 16 | (px[1] as usize) << 8 | px[2] as usize;
            let mut i = self.table[key];
            if i == TRANSPARENT {
                i = self.nq.index_of(&[px[0], px[1], px[2], 255]) as u8;
                self.table[key] = i;
            }
            out.push(i);
        }
    }
}

/// The default stride at `fps`: every step, or every n-th, so at most 25 frames a second.
pub fn default_stride(fps: f64) -> usize {
    (fps / DEFAULT_MAX_FPS).ceil().max(1.0) as usize
}

/// Writes `episodes` (each one's frames, one per control step, from [`reed_envs::Kinematics`])
/// to `out` as one looping animated GIF, the episodes one after another.
pub fn write_gif(
    out: &Path,
    scene: &Scene,
    episodes: &[&[Frame]],
    opts: &GifOptions,
) -> Result<GifReport, RasterError> {
    let t0 = Instant::now();
    if episodes.is_empty() || episodes.iter().any(|e| e.is_empty()) {
        return Err(RasterError::Empty("an episode without frames"));
    }
    let fps = scene.fps;
    let least = (fps * MIN_DELAY_S - 1e-9).ceil().max(1.0) as usize;
    let stride = opts.stride.unwrap_or_else(|| default_stride(fps).max(least));
    if stride == 0 || (stride as f64) / fps < MIN_DELAY_S - 1e-9 {
        return Err(RasterError::Stride { stride, fps, least });
    }
    if let Some(s) = opts.seconds
        && !(s.is_finite() && s > 0.0)
    {
        return Err(RasterError::Seconds(s));
    }
    // Which control steps are frames, per episode.
    let steps: Vec<Vec<usize>> = episodes
        .iter()
        .map(|e| (0..e.len()).step_by(stride).filter(|&i| opts.seconds.is_none_or(|s| i as f64 / fps < s)).collect())
        .collect();
    let heights: Vec<Vec<f64>> =
        episodes.iter().map(|e| smoothed_heights(&e.iter().map(|f| f.follow).collect::<Vec<_>>(), fps)).collect();
    let r = Renderer::new(scene, opts.size);
    let mut pm = r.pixmap();
    let draw = |pm: &mut Pixmap, ep: usize, i: usize| {
        let e = episodes[ep];
        let target = camera_target(scene, e[i].follow, heights[ep][i]);
        r.draw(pm, &e[i], target, (i + 1) as f64 / e.len() as f64)
    };

    // One palette for the file, from frames spread over all of it.
    let all: Vec<(usize, usize)> =
        steps.iter().enumerate().flat_map(|(ep, s)| s.iter().map(move |&i| (ep, i))).collect();
    let every = all.len().div_ceil(PALETTE_SAMPLES).max(1);
    let mut samples = Vec::new();
    for &(ep, i) in all.iter().step_by(every) {
        draw(&mut pm, ep, i)?;
        samples.extend_from_slice(pm.data());
    }
    let mut q = Quantiser::new(&samples);
    drop(samples);

    let io = |source| RasterError::Io { path: out.to_path_buf(), source };
    let encode = |source| RasterError::Encode { path: out.to_path_buf(), source };
    let file = std::fs::File::create(out).map_err(io)?;
    let (w, h) = (opts.size.width as usize, opts.size.height as usize);
    let mut enc = gif::Encoder::new(BufWriter::new(file), w as u16, h as u16, &q.palette()).map_err(encode)?;
    enc.set_repeat(gif::Repeat::Infinite).map_err(encode)?;
    let (mut prev, mut now, mut part) = (Vec::<u8>::new(), Vec::with_capacity(w * h), Vec::new());
    let (mut frames, mut centis) = (0usize, 0u64);
    for (ep, s) in steps.iter().enumerate() {
        for (j, &i) in s.iter().enumerate() {
            draw(&mut pm, ep, i)?;
            q.map(pm.data(), &mut now);
            // Real time: each frame lasts until the next one's step (rounded to the GIF's
            // centiseconds without drift); an episode's last frame a second longer.
            let cs = |step: usize| (100.0 * step as f64 / fps).round() as i64;
            let next = s.get(j + 1).map_or(cs(i + stride) + (100.0 * EPISODE_END_HOLD_S) as i64, |&n| cs(n));
            let delay = (next - cs(i)).clamp(2, u16::MAX as i64) as u16;
            centis += delay as u64;
            let mut f = gif::Frame { delay, dispose: gif::DisposalMethod::Keep, ..gif::Frame::default() };
            if prev.is_empty() {
                (f.width, f.height) = (w as u16, h as u16);
                f.buffer = std::borrow::Cow::Borrowed(&now);
                enc.write_frame(&f).map_err(encode)?;
            } else {
                // Only the rectangle that changed, what did not change in it transparent.
                let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
                for y in 0..h {
                    for x in 0..w {
                        if now[y * w + x] != prev[y * w + x] {
                            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
                        }
                    }
                }
                if x1 == 0 {
                    (x0, y0, x1, y1) = (0, 0, 1, 1);
                }
                part.clear();
                for y in y0..y1 {
                    for x in x0..x1 {
                        let k = y * w + x;
                        part.push(if now[k] == prev[k] { TRANSPARENT } else { now[k] });
                    }
                }
                (f.left, f.top, f.width, f.height) = (x0 as u16, y0 as u16, (x1 - x0) as u16, (y1 - y0) as u16);
                f.transparent = Some(TRANSPARENT);
                f.buffer = std::borrow::Cow::Borrowed(&part);
                enc.write_frame(&f).map_err(encode)?;
            }
            std::mem::swap(&mut prev, &mut now);
            frames += 1;
        }
    }
    enc.into_inner().map_err(encode)?.flush().map_err(io)?;
    let bytes = std::fs::metadata(out).map_err(io)?.len();
    Ok(GifReport {
        frames,
        bytes,
        stride,
        fps: fps / stride as f64,
        seconds: centis as f64 / 100.0,
        render_s: t0.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use reed_envs::{Kinematics, TaskName};

    #[test]
    fn sizes_parse_and_are_bounded() {
        assert_eq!("320x240".parse::<Size>().unwrap(), Size { width: 320, height: 240 });
        assert_eq!(" 64 X 48 ".parse::<Size>().unwrap(), Size { width: 64, height: 48 });
        assert!(matches!("320".parse::<Size>(), Err(RasterError::SizeSyntax(_))));
        assert!(matches!("axb".parse::<Size>(), Err(RasterError::SizeSyntax(_))));
        assert!(matches!("8x240".parse::<Size>(), Err(RasterError::Size { .. })));
        assert!(matches!("320x5000".parse::<Size>(), Err(RasterError::Size { .. })));
    }

    #[test]
    fn the_default_stride_keeps_frames_at_most_25_a_second() {
        assert_eq!(default_stride(40.0), 2);
        assert_eq!(default_stride(25.0), 1);
        assert_eq!(default_stride(80.0), 4);
    }

    #[test]
    fn the_camera_projects_its_target_to_the_centre() {
        let kin = Kinematics::new(TaskName::WalkerWalk).unwrap();
        let cam = Cam::new(kin.scene(), [1.0, 0.0, 1.2], 320.0, 240.0);
        let p = cam.project([1.0, 0.0, 1.2]);
        assert!((p[0] - 160.0).abs() < 1e-9 && (p[1] - 120.0).abs() < 1e-9, "{p:?}");
        assert!((p[2] - kin.scene().camera.distance).abs() < 1e-9);
        // +x is to the right and +z up in the side view (azimuth 90: looking along +y).
        assert!(cam.project([1.5, 0.0, 1.2])[0] > 160.0);
        assert!(cam.project([1.0, 0.0, 1.7])[1] < 120.0);
    }

    #[test]
    fn a_posed_walker_is_drawn_over_the_floor() {
        let mut kin = Kinematics::new(TaskName::WalkerWalk).unwrap();
        let mut q = vec![0.0; kin.nq()];
        q[0] = 0.3; // rootz: the torso above its rest height
        let frame = kin.frame(&q).unwrap();
        let scene = kin.scene().clone();
        let r = Renderer::new(&scene, Size::new(160, 120).unwrap());
        let mut pm = r.pixmap();
        r.draw(&mut pm, &frame, camera_target(&scene, frame.follow, frame.follow[2]), 0.5).unwrap();
        let px = |x: u32, y: u32| pm.pixel(x, y).unwrap().demultiply();
        // The body's warm colour at the centre, where the camera looks; the background is blue.
        let warm = (0..120).flat_map(|y| (0..160).map(move |x| (x, y))).filter(|&(x, y)| {
            let p = px(x, y);
            p.red() as i32 > p.blue() as i32 + 30
        });
        let warm: Vec<_> = warm.collect();
        assert!(warm.len() > 100, "{} warm pixels", warm.len());
        let (mx, my) = (
            warm.iter().map(|p| p.0 as f64).sum::<f64>() / warm.len() as f64,
            warm.iter().map(|p| p.1 as f64).sum::<f64>() / warm.len() as f64,
        );
        assert!((mx - 80.0).abs() < 20.0 && (my - 60.0).abs() < 40.0, "the body's centre {mx}, {my}");
        let corner = px(2, 2);
        assert!(corner.blue() > corner.red(), "the sky at the top");
        // The progress bar: half way along the bottom, lighter than the floor beside it.
        assert!(px(40, 118).red() > px(120, 118).red());
        // A frame of the wrong shape is refused, not drawn.
        let bad = Frame { poses: vec![0.0; 12], follow: frame.follow };
        assert!(matches!(r.draw(&mut pm, &bad, frame.follow, 0.0), Err(RasterError::Poses { .. })));
    }
}
