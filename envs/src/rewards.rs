//! `dm_control.utils.rewards.tolerance` and its sigmoids, for scalars.

/// The shape of the fall-off outside the bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sigmoid {
    Gaussian,
    Hyperbolic,
    LongTail,
    Reciprocal,
    Cosine,
    Linear,
    Quadratic,
    TanhSquared,
}

/// dm_control's default `value_at_margin`.
pub const DEFAULT_VALUE_AT_MARGIN: f64 = 0.1;

/// 1 when `x == 0`, falling towards 0 as |x| grows; `value_at_1` at |x| = 1.
pub fn sigmoid(x: f64, value_at_1: f64, kind: Sigmoid) -> f64 {
    use std::f64::consts::PI;
    match kind {
        Sigmoid::Gaussian => {
            let scale = (-2.0 * value_at_1.ln()).sqrt();
            (-0.5 * (x * scale).powi(2)).exp()
        }
        Sigmoid::Hyperbolic => {
            let scale = (1.0 / value_at_1).acosh();
            1.0 / (x * scale).cosh()
        }
        Sigmoid::LongTail => {
            let scale = (1.0 / value_at_1 - 1.0).sqrt();
            1.0 / ((x * scale).powi(2) + 1.0)
        }
        Sigmoid::Reciprocal => {
            let scale = 1.0 / value_at_1 - 1.0;
            1.0 / (x.abs() * scale + 1.0)
        }
        Sigmoid::Cosine => {
            let scale = (2.0 * value_at_1 - 1.0).acos() / PI;
            let sx = x * scale;
            if sx.abs() < 1.0 { (1.0 + (PI * sx).cos()) / 2.0 } else { 0.0 }
        }
        Sigmoid::Linear => {
            let sx = x * (1.0 - value_at_1);
            if sx.abs() < 1.0 { 1.0 - sx } else { 0.0 }
        }
        Sigmoid::Quadratic => {
            let sx = x * (1.0 - value_at_1).sqrt();
            if sx.abs() < 1.0 { 1.0 - sx * sx } else { 0.0 }
        }
        Sigmoid::TanhSquared => {
            let scale = (1.0 - value_at_1).sqrt().atanh();
            1.0 - (x * scale).tanh().powi(2)
        }
    }
}

/// 1 when `lower <= x <= upper`; outside, a sigmoid of the distance to the nearest bound in
/// units of `margin` (0 outside when `margin == 0`).
pub fn tolerance(x: f64, bounds: (f64, f64), margin: f64, kind: Sigmoid, value_at_margin: f64) -> f64 {
    let (lower, upper) = bounds;
    debug_assert!(lower <= upper && margin >= 0.0);
    let in_bounds = lower <= x && x <= upper;
    if in_bounds {
        1.0
    } else if margin == 0.0 {
        0.0
    } else {
        let d = if x < lower { lower - x } else { x - upper } / margin;
        sigmoid(d, value_at_margin, kind)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn value_at_margin_is_reached_at_one_margin() {
        for kind in [
            Sigmoid::Gaussian,
            Sigmoid::Hyperbolic,
            Sigmoid::LongTail,
            Sigmoid::Reciprocal,
            Sigmoid::Cosine,
            Sigmoid::Linear,
            Sigmoid::Quadratic,
            Sigmoid::TanhSquared,
        ] {
            let v = tolerance(3.0, (0.0, 1.0), 2.0, kind, 0.25);
            assert!((v - 0.25).abs() < 1e-12, "{kind:?}: {v}");
            assert_eq!(tolerance(0.5, (0.0, 1.0), 2.0, kind, 0.25), 1.0);
        }
    }

    #[test]
    fn zero_margin_is_a_step() {
        assert_eq!(tolerance(1.5, (0.0, 1.0), 0.0, Sigmoid::Gaussian, 0.1), 0.0);
        assert_eq!(tolerance(1.0, (0.0, 1.0), 0.0, Sigmoid::Gaussian, 0.1), 1.0);
    }

    #[test]
    fn linear_reaches_zero_past_its_support() {
        // walker's move reward: bounds (1, inf), margin 0.5, value_at_margin 0.5, linear.
        assert_eq!(tolerance(-1.0, (1.0, f64::INFINITY), 0.5, Sigmoid::Linear, 0.5), 0.0);
        let v = tolerance(0.75, (1.0, f64::INFINITY), 0.5, Sigmoid::Linear, 0.5);
        assert!((v - 0.75).abs() < 1e-15);
    }
}
