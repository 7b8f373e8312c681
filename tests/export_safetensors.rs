//! `foresight export --checkpoint DIR --to safetensors OUT` as a user runs it: the file parses
//! with the `safetensors` crate (Hugging Face's reference implementation, which Python's package
//! wraps), holds every parameter of the checkpoint's network with its values, and the JSON
//! beside it has the config, the normalizer and each tensor's sha256.

mod support;

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use foresight_policy::{Normalizer, PolicyConfig, Trainer, load_policy, save_checkpoint};
use sha2::{Digest, Sha256};
use std::process::Command;

/// Every float parameter's shape and values, in visiting order.
fn parameters<M: Module>(m: &M) -> Vec<(Vec<usize>, Vec<f32>)> {
    struct V(Vec<(Vec<usize>, Vec<f32>)>);
    impl ModuleVisitor for V {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            let t = p.val();
            let dims = t.dims().to_vec();
            self.0
                .push((dims, t.into_data().convert::<f32>().try_into_vec().unwrap()));
        }
    }
    let mut v = V(Vec::new());
    m.visit(&mut v);
    v.0
}

#[test]
fn a_checkpoint_exports_to_safetensors_with_its_values() {
    let tmp = tempfile::tempdir().unwrap();
    let (obs, act) = (7, 3);
    let config = PolicyConfig::new(act, obs, vec!["reach".into(), "push".into()])
        .with_horizon(4)
        .with_d_model(16)
        .with_depth(1);
    let mut normalizer = Normalizer::identity(obs, act);
    normalizer.obs.mean[2] = 0.25;
    let trainer = Trainer::new(config, normalizer).unwrap();
    let ckpt = tmp.path().join("ckpt");
    save_checkpoint(&trainer, &ckpt).unwrap();

    let out = tmp.path().join("export/policy.safetensors");
    let run = Command::new(env!("CARGO_BIN_EXE_foresight"))
        .args(["export", "--to", "safetensors", "--checkpoint"])
        .arg(&ckpt)
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("exported"), "{stdout}");

    let policy = load_policy(&ckpt, None).unwrap();
    let bytes = std::fs::read(&out).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut names = st.names();
    names.sort();
    assert!(
        names.iter().any(|n| n.starts_with("potential_head.")),
        "{names:?}"
    );
    let mut from_file: Vec<(Vec<usize>, Vec<u32>)> = st
        .tensors()
        .into_iter()
        .map(|(_, v)| {
            assert_eq!(v.dtype(), safetensors::Dtype::F32);
            let vals = v
                .data()
                .chunks_exact(4)
                .map(|c| u32::from_le_bytes(c.try_into().unwrap()))
                .collect();
            (v.shape().to_vec(), vals)
        })
        .collect();
    let mut from_model: Vec<(Vec<usize>, Vec<u32>)> = parameters(&policy.model)
        .into_iter()
        .map(|(s, v)| (s, v.iter().map(|x| x.to_bits()).collect()))
        .collect();
    from_file.sort();
    from_model.sort();
    assert_eq!(from_file.len(), from_model.len());
    assert!(
        from_file == from_model,
        "tensor values differ from the checkpoint's"
    );
    let params: usize = from_model.iter().map(|(_, v)| v.len()).sum();
    assert_eq!(params, policy.model.num_params());

    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(tmp.path().join("export/policy.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(json["format"], "foresight.policy-export");
    assert_eq!(json["parameters"], params);
    assert_eq!(json["config"]["obs_dim"], obs);
    assert_eq!(json["config"]["tasks"][1], "push");
    assert_eq!(json["normalizer"]["obs"]["mean"][2], 0.25);
    let tensors = json["tensors"].as_array().unwrap();
    assert_eq!(tensors.len(), names.len());
    for t in tensors {
        let name = t["name"].as_str().unwrap();
        let view = st.tensor(name).unwrap();
        let shape: Vec<usize> = t["shape"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| d.as_u64().unwrap() as usize)
            .collect();
        assert_eq!(shape, view.shape(), "{name}");
        assert_eq!(t["sha256"], format!("{:x}", Sha256::digest(view.data())));
    }

    // Python's `safetensors` package opens the same file: names, shapes, sha256 of each
    // tensor's bytes against the JSON, finite values (examples/python/check_safetensors.py).
    if let Some(python) = support::python_for(
        "safetensors, numpy",
        "CI_REQUIRE_PYTHON_SAFETENSORS",
        "the Python safetensors check",
    ) {
        let text = support::run_python_example(&python, "check_safetensors.py", &[out.as_os_str()]);
        assert!(!text.contains("FAIL"), "{text}");
        assert!(text.contains(&params.to_string()), "{text}");
    }

    // Not a *.safetensors name, or not a checkpoint: a clear error, no panic.
    for (ck, o, want) in [
        (
            &ckpt,
            tmp.path().join("x.bin"),
            "name the output file *.safetensors",
        ),
        (
            &tmp.path().join("none"),
            tmp.path().join("y.safetensors"),
            "loading the policy checkpoint",
        ),
    ] {
        let run = Command::new(env!("CARGO_BIN_EXE_foresight"))
            .args(["export", "--to", "safetensors", "--checkpoint"])
            .arg(ck)
            .arg(&o)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success());
        assert!(stderr.contains(want), "{stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
}
