//! Checkpoints: every tensor of the agent (network weights, log-std, Adam moments) in one
//! safetensors file, with the scalars (iteration, learning rate, Adam step counts, the layer
//! sizes, and what the caller adds, such as the run's config) in its metadata. Written
//! atomically: a temporary file renamed into place, so a kill at any moment leaves the
//! previous checkpoint intact.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

use crate::mlp::Mlp;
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

pub(crate) fn err(file: &Path, message: impl Into<String>) -> CheckpointError {
    CheckpointError {
        file: file.to_path_buf(),
        message: message.into(),
    }
}

fn bytes(x: &[f32]) -> Vec<u8> {
    x.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn bytes64(x: &[f64]) -> Vec<u8> {
    x.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// One named tensor: dtype (F32 or F64), shape, little-endian bytes.
pub(crate) type Tensor = (String, Dtype, Vec<usize>, Vec<u8>);

/// The weights of `net` as `{prefix}.{layer}.weight` `[in][out]` and `.bias` `[out]`.
pub(crate) fn mlp_tensors(prefix: &str, net: &Mlp, out: &mut Vec<Tensor>) {
    for l in 0..net.layers() {
        let (i, o) = (net.sizes[l], net.sizes[l + 1]);
        let off = net.offset(l);
        out.push((
            format!("{prefix}.{l}.weight"),
            Dtype::F32,
            vec![i, o],
            bytes(&net.params[off..off + i * o]),
        ));
        out.push((
            format!("{prefix}.{l}.bias"),
            Dtype::F32,
            vec![o],
            bytes(&net.params[off + i * o..off + i * o + o]),
        ));
    }
}

/// The tensors of `ppo` by name.
fn tensors(ppo: &Ppo) -> Vec<Tensor> {
    let mut out = Vec::new();
    mlp_tensors("actor", &ppo.actor, &mut out);
    mlp_tensors("critic", &ppo.critic, &mut out);
    out.push((
        "log_std".into(),
        Dtype::F32,
        vec![ppo.log_std.len()],
        bytes(&ppo.log_std),
    ));
    for (k, name) in ["actor", "critic", "log_std"].iter().enumerate() {
        let n = ppo.opt[k].m.len();
        out.push((
            format!("adam.{name}.m"),
            Dtype::F32,
            vec![n],
            bytes(&ppo.opt[k].m),
        ));
        out.push((
            format!("adam.{name}.v"),
            Dtype::F32,
            vec![n],
            bytes(&ppo.opt[k].v),
        ));
    }
    for (name, norm) in [
        ("obs_norm", &ppo.obs_norm),
        ("critic_norm", &ppo.critic_norm),
        ("value_norm", &ppo.value_norm),
    ] {
        if let Some(nm) = norm {
            let d = nm.dim();
            out.push((
                format!("{name}.mean"),
                Dtype::F64,
                vec![d],
                bytes64(&nm.mean),
            ));
            out.push((format!("{name}.var"), Dtype::F64, vec![d], bytes64(&nm.var)));
            out.push((
                format!("{name}.count"),
                Dtype::F64,
                vec![1],
                bytes64(&[nm.count]),
            ));
        }
    }
    out
}

/// Serialises `tensors` with `meta` and writes them to `path` atomically.
pub(crate) fn write_tensors(
    tensors: &[Tensor],
    meta: HashMap<String, String>,
    path: &Path,
) -> Result<(), CheckpointError> {
    let views: Vec<(String, TensorView)> = tensors
        .iter()
        .map(|(n, dtype, shape, b)| {
            (
                n.clone(),
                TensorView::new(*dtype, shape.clone(), b).expect("shape matches data"),
            )
        })
        .collect();
    let data = safetensors::serialize(views, Some(meta)).map_err(|e| err(path, e.to_string()))?;
    let data = sorted_header(data).map_err(|e| err(path, e))?;
    let tmp = path.with_extension("safetensors.tmp");
    std::fs::write(&tmp, data).map_err(|e| err(&tmp, e.to_string()))?;
    std::fs::rename(&tmp, path).map_err(|e| err(path, e.to_string()))
}

/// `data` (a serialised safetensors file) with its JSON header's keys in sorted order. The
/// crate writes the metadata from a `HashMap`, whose order changes from process to process;
/// sorted, the same state gives the same bytes (a run and its resumed twin can be compared
/// with `cmp`).
fn sorted_header(data: Vec<u8>) -> Result<Vec<u8>, String> {
    let bad = || "serialised header unreadable".to_string();
    let n = u64::from_le_bytes(
        data.get(..8)
            .ok_or_else(bad)?
            .try_into()
            .map_err(|_| bad())?,
    ) as usize;
    let header = data.get(8..8 + n).ok_or_else(bad)?;
    // serde_json's maps are ordered by key (no `preserve_order` feature in this workspace).
    let value: serde_json::Value = serde_json::from_slice(header).map_err(|e| e.to_string())?;
    let mut text = serde_json::to_string(&value).map_err(|e| e.to_string())?;
    // The crate pads its header with spaces to a multiple of 8 bytes (aligned tensor data).
    while text.len() % 8 != 0 {
        text.push(' ');
    }
    let mut out = Vec::with_capacity(8 + text.len() + data.len() - 8 - n);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(text.as_bytes());
    out.extend_from_slice(&data[8 + n..]);
    Ok(out)
}

/// Tensor bytes by name.
pub(crate) type TensorBytes = HashMap<String, Vec<u8>>;

/// Reads `path` and checks that every tensor of `want` is present with its dtype and shape;
/// returns the tensors' bytes by name and the metadata.
pub(crate) fn read_tensors(
    path: &Path,
    want: &[Tensor],
) -> Result<(TensorBytes, HashMap<String, String>), CheckpointError> {
    let data = std::fs::read(path).map_err(|e| err(path, e.to_string()))?;
    let st = SafeTensors::deserialize(&data)
        .map_err(|e| err(path, format!("not a valid safetensors file ({e})")))?;
    let (_, meta) = SafeTensors::read_metadata(&data).map_err(|e| err(path, e.to_string()))?;
    let meta: HashMap<String, String> = meta.metadata().clone().unwrap_or_default();
    let mut values = HashMap::new();
    for (name, dtype, shape, _) in want {
        let t = st
            .tensor(name)
            .map_err(|_| err(path, format!("tensor '{name}' is missing")))?;
        if t.dtype() != *dtype {
            return Err(err(
                path,
                format!("tensor '{name}' is {:?}, expected {dtype:?}", t.dtype()),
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
        // A diverged run's NaN, or a corrupted file, would train or act on garbage.
        let finite = match dtype {
            Dtype::F32 => f32s(t.data()).iter().all(|v| v.is_finite()),
            Dtype::F64 => f64s(t.data()).iter().all(|v| v.is_finite()),
            _ => true,
        };
        if !finite {
            return Err(err(
                path,
                format!("tensor '{name}' holds NaN or infinite values"),
            ));
        }
        values.insert(name.clone(), t.data().to_vec());
    }
    Ok((values, meta))
}

pub(crate) fn f32s(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

pub(crate) fn f64s(b: &[u8]) -> Vec<f64> {
    b.chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect()
}

/// Copies the `{prefix}.*` weights in `values` into `net`.
pub(crate) fn load_mlp(prefix: &str, net: &mut Mlp, values: &HashMap<String, Vec<u8>>) {
    for l in 0..net.layers() {
        let (i, o) = (net.sizes[l], net.sizes[l + 1]);
        let off = net.offset(l);
        net.params[off..off + i * o]
            .copy_from_slice(&f32s(&values[&format!("{prefix}.{l}.weight")]));
        net.params[off + i * o..off + i * o + o]
            .copy_from_slice(&f32s(&values[&format!("{prefix}.{l}.bias")]));
    }
}

/// A ChaCha generator from `seed_hex,stream,word_pos`.
fn parse_rng(text: &str) -> Option<ChaCha8Rng> {
    let mut parts = text.split(',');
    let hex = parts.next()?;
    if hex.len() != 64 {
        return None;
    }
    let mut seed = [0u8; 32];
    for (i, b) in seed.iter_mut().enumerate() {
        *b = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).ok()?;
    }
    let mut rng = ChaCha8Rng::from_seed(seed);
    rng.set_stream(parts.next()?.parse().ok()?);
    rng.set_word_pos(parts.next()?.parse().ok()?);
    parts.next().is_none().then_some(rng)
}

/// A metadata entry, or an error naming it.
pub(crate) fn meta_field<'a>(
    meta: &'a HashMap<String, String>,
    path: &Path,
    k: &str,
) -> Result<&'a str, CheckpointError> {
    meta.get(k)
        .map(|s| s.as_str())
        .ok_or_else(|| err(path, format!("metadata '{k}' is missing")))
}

/// The metadata of the checkpoint at `path`, read from its header alone (the tensors are
/// checked by [`load`]).
pub fn metadata(path: &Path) -> Result<HashMap<String, String>, CheckpointError> {
    let data = std::fs::read(path).map_err(|e| err(path, e.to_string()))?;
    let (_, meta) = SafeTensors::read_metadata(&data)
        .map_err(|e| err(path, format!("not a valid safetensors file ({e})")))?;
    Ok(meta.metadata().clone().unwrap_or_default())
}

/// Writes `ppo` at `iteration` to `path` atomically; `extra` goes into the metadata.
pub fn save(
    ppo: &Ppo,
    iteration: usize,
    extra: &[(&str, String)],
    path: &Path,
) -> Result<(), CheckpointError> {
    let t = tensors(ppo);
    let mut meta: HashMap<String, String> = HashMap::new();
    meta.insert("iteration".into(), iteration.to_string());
    meta.insert("lr".into(), ppo.lr.to_string());
    meta.insert(
        "adam_steps".into(),
        format!("{},{},{}", ppo.opt[0].t, ppo.opt[1].t, ppo.opt[2].t),
    );
    let seed: String = ppo
        .rng
        .get_seed()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    meta.insert(
        "rng".into(),
        format!("{seed},{},{}", ppo.rng.get_stream(), ppo.rng.get_word_pos()),
    );
    meta.insert("actor_sizes".into(), format!("{:?}", ppo.actor.sizes));
    meta.insert("critic_sizes".into(), format!("{:?}", ppo.critic.sizes));
    for (k, v) in extra {
        meta.insert((*k).into(), v.clone());
    }
    write_tensors(&t, meta, path)
}

/// Loads a checkpoint into `ppo` (whose sizes must match); returns the iteration and the
/// metadata. Nothing in `ppo` changes unless every tensor is present and of the right shape.
pub fn load(
    ppo: &mut Ppo,
    path: &Path,
) -> Result<(usize, HashMap<String, String>), CheckpointError> {
    let want = tensors(ppo);
    let (values, meta) = read_tensors(path, &want)?;
    let mut staged = ppo.clone();
    load_mlp("actor", &mut staged.actor, &values);
    load_mlp("critic", &mut staged.critic, &values);
    staged.log_std.copy_from_slice(&f32s(&values["log_std"]));
    for (k, name) in ["actor", "critic", "log_std"].iter().enumerate() {
        staged.opt[k]
            .m
            .copy_from_slice(&f32s(&values[&format!("adam.{name}.m")]));
        staged.opt[k]
            .v
            .copy_from_slice(&f32s(&values[&format!("adam.{name}.v")]));
    }
    for (name, norm) in [
        ("obs_norm", &mut staged.obs_norm),
        ("critic_norm", &mut staged.critic_norm),
        ("value_norm", &mut staged.value_norm),
    ] {
        if let Some(nm) = norm {
            nm.mean = f64s(&values[&format!("{name}.mean")]);
            nm.var = f64s(&values[&format!("{name}.var")]);
            nm.count = f64s(&values[&format!("{name}.count")])[0];
            if nm.var.iter().any(|&v| v < 0.0) || nm.count < 0.0 {
                return Err(err(
                    path,
                    format!("tensor '{name}.var' or '{name}.count' is negative"),
                ));
            }
        }
    }
    let field = |k: &str| meta_field(&meta, path, k);
    let iteration: usize = field("iteration")?
        .parse()
        .map_err(|_| err(path, "metadata 'iteration' is not a number"))?;
    staged.lr = field("lr")?
        .parse()
        .ok()
        .filter(|lr: &f32| lr.is_finite() && *lr > 0.0)
        .ok_or_else(|| err(path, "metadata 'lr' is not a positive number"))?;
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
    staged.rng =
        parse_rng(field("rng")?).ok_or_else(|| err(path, "metadata 'rng' is malformed"))?;
    *ppo = staged;
    Ok((iteration, meta))
}
