//! `--device` and `FORESIGHT_DEVICE`: a device this build lacks, or a misspelled one, is refused
//! before any work, with the fix named.

use std::process::Command;

fn pretrain(out: &std::path::Path, device_flag: Option<&str>, env: Option<&str>) -> (bool, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_foresight"));
    if let Some(d) = device_flag {
        c.args(["--device", d]);
    }
    if let Some(d) = env {
        c.env("FORESIGHT_DEVICE", d);
    }
    let o = c
        .args(["pretrain", "--steps", "1", "--out"])
        .arg(out)
        .output()
        .unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn a_device_this_build_lacks_or_a_misspelled_one_is_refused_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("base");
    let (ok, err) = pretrain(&out, Some("tpu:0"), None);
    assert!(!ok && err.contains("use `cpu`, `cuda`"), "{err}");
    #[cfg(not(feature = "wgpu"))]
    {
        let (ok, err) = pretrain(&out, Some("wgpu"), None);
        assert!(!ok && err.contains("--features wgpu"), "{err}");
    }
    #[cfg(not(feature = "cuda"))]
    {
        let (ok, err) = pretrain(&out, None, Some("cuda:1"));
        assert!(
            !ok && err.contains("device `cuda:1`") && err.contains("--features cuda"),
            "{err}"
        );
    }
    assert!(!out.exists(), "a refused start wrote {}", out.display());
}
