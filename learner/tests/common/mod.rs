//! Helpers shared by the learner's integration tests.

use tch::Tensor;

/// Autograd's gradient of `loss` w.r.t. every entry of `params` (a few per tensor) against
/// central differences.
pub fn check_gradients(name: &str, params: &[Tensor], loss: &dyn Fn() -> Tensor) {
    for p in params {
        let _ = p.grad().defined().then(|| p.grad().zero_());
    }
    loss().backward();
    let h = 1e-6;
    let mut checked = 0;
    for p in params {
        let g = p.grad().view([-1]);
        let n = g.size()[0];
        for i in [0, n / 3, n / 2, n - 1] {
            let flat = p.view([-1]);
            let orig = flat.double_value(&[i]);
            let at = |v: f64| {
                tch::no_grad(|| {
                    let _ = flat.get(i).fill_(v);
                });
                tch::no_grad(|| loss().double_value(&[]))
            };
            let fd = (at(orig + h) - at(orig - h)) / (2.0 * h);
            at(orig);
            let ag = g.double_value(&[i]);
            assert!(
                (fd - ag).abs() <= 1e-6 * ag.abs().max(1.0),
                "{name}: param entry {i}: autograd {ag:e}, finite difference {fd:e}"
            );
            checked += 1;
        }
    }
    assert!(checked > 0);
}
