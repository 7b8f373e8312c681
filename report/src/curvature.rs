//! Trajectory curvature kappa in the success-potential subspace (Table 6, Figure 9a, remark A.2).
//!
//! The paper reports kappa without a formula. We use the quantity that decides whether one Euler
//! step is exact: how far the velocity along the integrated path strays from the straight-line
//! displacement. With the potential coordinates x_0, ..., x_N of an N-step Euler path (each in
//! R^H), v_i = N (x_{i+1} - x_i) and D = x_N - x_0 (the mean of the v_i):
//!
//!   kappa = (1/N) sum_i ||v_i - D|| / ||D||
//!
//! kappa = 0 exactly when the path is a straight line run at constant speed, which is when the
//! one-step estimate x_0 + v(x_0, 0) of Eq. 12 equals the N-step endpoint.

/// kappa of one path of states (N + 1 points); `None` for fewer than 2 points or a path that
/// ends where it starts (||D|| < 1e-9).
pub fn curvature(states: &[Vec<f64>]) -> Option<f64> {
    if states.len() < 2 {
        return None;
    }
    let n = states.len() - 1;
    let first = &states[0];
    let last = &states[n];
    let d: Vec<f64> = last.iter().zip(first).map(|(b, a)| b - a).collect();
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let dn = norm(&d);
    if dn < 1e-9 {
        return None;
    }
    let dev: f64 = states
        .windows(2)
        .map(|w| {
            let v: Vec<f64> = w[1]
                .iter()
                .zip(&w[0])
                .zip(&d)
                .map(|((b, a), di)| (b - a) * n as f64 - di)
                .collect();
            norm(&v)
        })
        .sum();
    Some(dev / n as f64 / dn)
}

/// Fraction of values strictly below `threshold` (`None` for no values).
pub fn fraction_below(values: &[f64], threshold: f64) -> Option<f64> {
    (!values.is_empty())
        .then(|| values.iter().filter(|&&v| v < threshold).count() as f64 / values.len() as f64)
}
