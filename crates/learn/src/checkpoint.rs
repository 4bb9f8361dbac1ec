//! Checkpoints: every tensor of the agent (network weights, log-std, Adam moments) in one
//! safetensors file, with the scalars (iteration, learning rate, Adam step counts, the layer
//! sizes) in its metadata. Written atomically: a temporary file renamed into place, so a kill
//! at any moment leaves the previous checkpoint intact.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

use crate::ppo::Ppo;

/// A checkpoint that could not be written or read.
#[derive(Debug, thiserror::Error)]
#[error("{}: {message}", file.display())]
pub struct CheckpointError {
    /// The file.
    pub file: PathBuf,
    /// What is wrong (names the tensor when one is at fault).
    pub message: String,
}

fn err(file: &Path, message: impl Into<String>) -> CheckpointError {
    CheckpointError {
        file: file.to_path_buf(),
        message: message.into(),
    }
}

fn bytes(x: &[f32]) -> Vec<u8> {
    x.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// The tensors of `ppo` by name.
fn tensors(ppo: &Ppo) -> Vec<(String, Vec<usize>, Vec<u8>)> {
    let mut out = Vec::new();
    for (net_name, net) in [("actor", &ppo.actor), ("critic", &ppo.critic)] {
        for l in 0..net.layers() {
            let (i, o) = (net.sizes[l], net.sizes[l + 1]);
            let off = net.offset(l);
            out.push((
                format!("{net_name}.{l}.weight"),
                vec![i, o],
                bytes(&net.params[off..off + i * o]),
            ));
            out.push((
                format!("{net_name}.{l}.bias"),
                vec![o],
                bytes(&net.params[off + i * o..off + i * o + o]),
            ));
        }
    }
    out.push((
        "log_std".into(),
        vec![ppo.log_std.len()],
        bytes(&ppo.log_std),
    ));
    for (k, name) in ["actor", "critic", "log_std"].iter().enumerate() {
        let n = ppo.opt[k].m.len();
        out.push((format!("adam.{name}.m"), vec![n], bytes(&ppo.opt[k].m)));
        out.push((format!("adam.{name}.v"), vec![n], bytes(&ppo.opt[k].v)));
    }
    out
}

/// Writes `ppo` at `iteration` to `path` atomically; `extra` goes into the metadata.
pub fn save(
    ppo: &Ppo,
    iteration: usize,
    extra: &[(&str, String)],
    path: &Path,
) -> Result<(), CheckpointError> {
    let t = tensors(ppo);
    let views: Vec<(String, TensorView)> = t
        .iter()
        .map(|(n, shape, b)| {
            (
                n.clone(),
                TensorView::new(Dtype::F32, shape.clone(), b).expect("shape matches data"),
            )
        })
        .collect();
    let mut meta: HashMap<String, String> = HashMap::new();
    meta.insert("iteration".into(), iteration.to_string());
    meta.insert("lr".into(), ppo.lr.to_string());
    meta.insert(
        "adam_steps".into(),
        format!("{},{},{}", ppo.opt[0].t, ppo.opt[1].t, ppo.opt[2].t),
    );
    meta.insert("actor_sizes".into(), format!("{:?}", ppo.actor.sizes));
    meta.insert("critic_sizes".into(), format!("{:?}", ppo.critic.sizes));
    for (k, v) in extra {
        meta.insert((*k).into(), v.clone());
    }
    let data = safetensors::serialize(views, Some(meta)).map_err(|e| err(path, e.to_string()))?;
    let tmp = path.with_extension("safetensors.tmp");
    std::fs::write(&tmp, data).map_err(|e| err(&tmp, e.to_string()))?;
    std::fs::rename(&tmp, path).map_err(|e| err(path, e.to_string()))
}

/// Loads a checkpoint into `ppo` (whose sizes must match); returns the iteration and the
/// metadata. Nothing in `ppo` changes unless every tensor is present and of the right shape.
pub fn load(
    ppo: &mut Ppo,
    path: &Path,
) -> Result<(usize, HashMap<String, String>), CheckpointError> {
    let data = std::fs::read(path).map_err(|e| err(path, e.to_string()))?;
    let st = SafeTensors::deserialize(&data)
        .map_err(|e| err(path, format!("not a valid safetensors file ({e})")))?;
    let (_, meta) = SafeTensors::read_metadata(&data).map_err(|e| err(path, e.to_string()))?;
    let meta: HashMap<String, String> = meta.metadata().clone().unwrap_or_default();
    let mut staged = ppo.clone();
    let want = tensors(ppo);
    let mut values: HashMap<String, Vec<f32>> = HashMap::new();
    for (name, shape, _) in &want {
        let t = st
            .tensor(name)
            .map_err(|_| err(path, format!("tensor '{name}' is missing")))?;
        if t.dtype() != Dtype::F32 {
            return Err(err(
                path,
                format!("tensor '{name}' is {:?}, expected F32", t.dtype()),
            ));
        }
        if t.shape() != shape.as_slice() {
            return Err(err(
                path,
                format!(
                    "tensor '{name}' has shape {:?}, expected {:?}",
                    t.shape(),
                    shape
                ),
            ));
        }
        let v: Vec<f32> = t
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        values.insert(name.clone(), v);
    }
    for (net_name, net) in [("actor", &mut staged.actor), ("critic", &mut staged.critic)] {
        for l in 0..net.layers() {
            let (i, o) = (net.sizes[l], net.sizes[l + 1]);
            let off = net.offset(l);
            net.params[off..off + i * o]
                .copy_from_slice(&values[&format!("{net_name}.{l}.weight")]);
            net.params[off + i * o..off + i * o + o]
                .copy_from_slice(&values[&format!("{net_name}.{l}.bias")]);
        }
    }
    staged.log_std.copy_from_slice(&values["log_std"]);
    for (k, name) in ["actor", "critic", "log_std"].iter().enumerate() {
        staged.opt[k]
            .m
            .copy_from_slice(&values[&format!("adam.{name}.m")]);
        staged.opt[k]
            .v
            .copy_from_slice(&values[&format!("adam.{name}.v")]);
    }
    let field = |k: &str| {
        meta.get(k)
            .cloned()
            .ok_or_else(|| err(path, format!("metadata '{k}' is missing")))
    };
    let iteration: usize = field("iteration")?
        .parse()
        .map_err(|_| err(path, "metadata 'iteration' is not a number"))?;
    staged.lr = field("lr")?
        .parse()
        .map_err(|_| err(path, "metadata 'lr' is not a number"))?;
    let steps: Vec<u64> = field("adam_steps")?
        .split(',')
        .filter_map(|s| s.parse().ok())
        .collect();
    if steps.len() != 3 {
        return Err(err(path, "metadata 'adam_steps' is malformed"));
    }
    for k in 0..3 {
        staged.opt[k].t = steps[k];
    }
    *ppo = staged;
    Ok((iteration, meta))
}
