//! `foresight export --checkpoint DIR --to safetensors OUT`: a policy's weights as a
//! safetensors file that any framework reads (Python's `safetensors` package, PyTorch, JAX),
//! and beside it a JSON file with the configuration, the normalization statistics and the
//! tensor list with each tensor's sha256 (docs/checkpoint-export.md).

use anyhow::Context as _;
use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use clap::Args;
use foresight_policy::AnyPolicy;
use safetensors::tensor::{Dtype, TensorView};
use serde::Serialize;
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum ExportFormat {
    /// safetensors (float32, little-endian, row-major) plus a JSON of config and normalization.
    Safetensors,
}

#[derive(Args)]
pub struct ExportArgs {
    /// A ForesightFlow policy checkpoint (e.g. data/base-v12).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Target format.
    #[arg(long, value_enum)]
    pub to: ExportFormat,
    /// The output file (`policy.safetensors`); the JSON goes beside it (`policy.json`).
    pub out: PathBuf,
}

/// The `format` of the JSON file beside the weights.
pub const FORMAT: &str = "foresight.policy-export";
/// Its version.
pub const VERSION: u32 = 1;

/// One float tensor of the network: its dotted module path, shape and values.
pub struct NamedTensor {
    pub name: String,
    pub shape: Vec<usize>,
    pub values: Vec<f32>,
}

/// Every float parameter of `module`, named by its module path (`trunk.layers.0.weight`), in
/// visiting order.
pub fn named_tensors<M: Module>(module: &M) -> Vec<NamedTensor> {
    struct Collect {
        path: Vec<String>,
        out: Vec<NamedTensor>,
    }
    impl ModuleVisitor for Collect {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let t = param.val();
            let shape = t.dims().to_vec();
            let values = t
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .expect("float32 data after convert");
            self.out.push(NamedTensor {
                name: self.path.join("."),
                shape,
                values,
            });
        }
    }
    let mut c = Collect {
        path: Vec::new(),
        out: Vec::new(),
    };
    module.visit(&mut c);
    c.out
}

#[derive(Serialize)]
struct TensorEntry<'a> {
    name: &'a str,
    shape: &'a [usize],
    dtype: &'static str,
    /// sha256 of the tensor's bytes as stored (float32 little-endian, row-major).
    sha256: String,
}

fn le_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// The JSON file beside `out`: `out` with the extension `json`.
pub fn json_path(out: &Path) -> PathBuf {
    out.with_extension("json")
}

pub fn run(args: ExportArgs) -> anyhow::Result<()> {
    let ExportFormat::Safetensors = args.to;
    export_safetensors(&args.checkpoint, &args.out)
}

/// Writes the weights of the checkpoint at `checkpoint` to `out` and the JSON beside it.
pub fn export_safetensors(checkpoint: &Path, out: &Path) -> anyhow::Result<()> {
    anyhow::ensure!(
        out.extension().is_some_and(|e| e == "safetensors"),
        "{}: name the output file *.safetensors (the JSON goes beside it as *.json)",
        out.display()
    );
    let policy = foresight_policy::load_any_policy(checkpoint)
        .with_context(|| format!("loading the policy checkpoint {}", checkpoint.display()))?;
    let AnyPolicy::ForesightFlow(policy) = policy else {
        anyhow::bail!(
            "{}: an IDQL or FQL baseline checkpoint; export takes a ForesightFlow policy \
             (pretrain, learner or reproduce checkpoints)",
            checkpoint.display()
        );
    };
    let tensors = named_tensors(&policy.model);
    let mut seen = HashMap::new();
    for t in &tensors {
        anyhow::ensure!(
            seen.insert(t.name.clone(), ()).is_none(),
            "two parameters share the name `{}`",
            t.name
        );
        anyhow::ensure!(
            t.values.iter().all(|x| x.is_finite()),
            "{}: tensor `{}` has non-finite values; export a healthy checkpoint",
            checkpoint.display(),
            t.name
        );
    }
    let bytes: Vec<Vec<u8>> = tensors.iter().map(|t| le_bytes(&t.values)).collect();
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .zip(&bytes)
        .map(|(t, b)| {
            TensorView::new(Dtype::F32, t.shape.clone(), b)
                .map(|v| (t.name.clone(), v))
                .map_err(|e| anyhow::anyhow!("tensor `{}`: {e}", t.name))
        })
        .collect::<anyhow::Result<_>>()?;
    let metadata: HashMap<String, String> = [
        ("format".to_string(), "pt".to_string()),
        ("producer".to_string(), "foresight".to_string()),
        ("foresight_export".to_string(), FORMAT.to_string()),
    ]
    .into_iter()
    .collect();
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    safetensors::serialize_to_file(views, Some(metadata), out)
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", out.display()))?;

    let entries: Vec<TensorEntry<'_>> = tensors
        .iter()
        .zip(&bytes)
        .map(|(t, b)| TensorEntry {
            name: &t.name,
            shape: &t.shape,
            dtype: "F32",
            sha256: format!("{:x}", Sha256::digest(b)),
        })
        .collect();
    let params: usize = tensors.iter().map(|t| t.values.len()).sum();
    let json = serde_json::json!({
        "format": FORMAT,
        "version": VERSION,
        "checkpoint": checkpoint.display().to_string(),
        "weights": out.file_name().map(|n| n.to_string_lossy().into_owned()),
        "parameters": params,
        "config": serde_json::to_value(&policy.config)?,
        "normalizer": serde_json::to_value(&policy.normalizer)?,
        "tensors": entries,
    });
    let jpath = json_path(out);
    std::fs::write(&jpath, serde_json::to_string_pretty(&json)? + "\n")
        .with_context(|| format!("writing {}", jpath.display()))?;
    println!(
        "exported {} tensors ({params} parameters) of {} to {} and {}",
        tensors.len(),
        checkpoint.display(),
        out.display(),
        jpath.display()
    );
    Ok(())
}
