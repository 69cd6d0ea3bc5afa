//! Smoke file replaced below.
pub fn cpu_ok() -> bool {
    let t = tch::Tensor::from_slice(&[1.0f32, 2.0]);
    (t.sum(tch::Kind::Float).double_value(&[]) - 3.0).abs() < 1e-6
}
#[cfg(test)]
mod tests {
    #[test]
    fn libtorch_loads() {
        assert!(super::cpu_ok());
    }
}
