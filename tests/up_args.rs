//! `foresight up`'s refusals, before any work: a start the actors cannot act from.

use std::process::Command;

#[test]
fn up_refuses_to_start_the_joint_flow_from_the_base_without_an_offline_phase() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |extra: &[(&str, &str)]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_foresight"));
        c.args(["up", "--offline-steps", "0", "--run-dir"])
            .arg(tmp.path().join("run"))
            .arg("--dataset")
            .arg(tmp.path().join("no-dataset"))
            .arg("--base")
            .arg(tmp.path().join("no-base"));
        for (k, v) in extra {
            c.env(k, v);
        }
        c.output().unwrap()
    };
    // up's own recipe is the separate coupling; the learner's default, the joint flow, is refused
    let out = run(&[("FORESIGHT_LEARNER__MODEL__POTENTIAL_COUPLING", "joint")]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--offline-steps 0") && err.contains("POTENTIAL_COUPLING=separate"),
        "{err}"
    );
    // nothing was trained or generated
    assert!(!tmp.path().join("no-base").exists() && !tmp.path().join("no-dataset").exists());
    // --no-base with no offline phase would act with an untrained network
    let mut c = Command::new(env!("CARGO_BIN_EXE_foresight"));
    let out = c
        .args(["up", "--no-base", "--offline-steps", "0", "--run-dir"])
        .arg(tmp.path().join("run2"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--no-base trains the first policy"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
