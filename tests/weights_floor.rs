//! The learner's time floor on weights (issue 13): with `publish_every = 1` a tiny learner
//! takes many steps a second, but versions come at most once per `publish_min_interval_s`, so
//! a fast learner cannot flood its actors (and the zenoh transports under them) with weights.

mod support;

use std::time::{Duration, Instant};
use support::*;

#[test]
fn weights_come_no_faster_than_the_floor_whatever_the_step_rate() {
    let dir = TempDir::new("weights-floor");
    let d = dir.path();
    small_dataset(&d.join("dataset"), 1);
    let ns = namespace("wfloor");
    let (_router, endpoint) = Proc::router(&ns);
    let args = learner_args(
        &endpoint,
        &ns,
        d,
        &[
            "--set",
            "publish_every=1",
            "--set",
            "publish_min_interval_s=1.5",
        ],
    );
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let learner = Proc::foresight("learner", &args);
    let m = learner.metrics_addr();
    let long = Duration::from_secs(240);
    let v0 = wait_for(long, || {
        let v = metric(m, "foresight_learner_weights_version");
        (v >= 1.0).then_some(v)
    })
    .expect("the learner publishes a first version");
    let (t0, s0) = (Instant::now(), metric(m, "foresight_learner_train_step"));
    // a window in which the learner takes many more steps than the floor allows versions
    let s1 = wait_for(long, || {
        let s = metric(m, "foresight_learner_train_step");
        (s >= s0 + 40.0 && t0.elapsed() >= Duration::from_secs(6)).then_some(s)
    })
    .expect("the tiny learner keeps training");
    let (v1, secs) = (
        metric(m, "foresight_learner_weights_version"),
        t0.elapsed().as_secs_f64(),
    );
    let allowed = (secs / 1.5).floor() + 1.0;
    assert!(
        v1 - v0 <= allowed,
        "{} versions in {secs:.1} s over {} steps: the 1.5 s floor allows at most {allowed}",
        v1 - v0,
        s1 - s0
    );
    assert!(v1 - v0 >= 1.0, "no version at all in {secs:.1} s");
    assert!(
        s1 - s0 > 2.0 * (v1 - v0),
        "the floor was not what held the versions back ({} steps, {} versions)",
        s1 - s0,
        v1 - v0
    );
}
