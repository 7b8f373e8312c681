//! What the examples share (not an example itself: cargo builds only `examples/*.rs`).

/// The environment variable `k` parsed as `T`, or `d` when it is unset or does not parse.
pub fn env<T: std::str::FromStr>(k: &str, d: T) -> T {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}
