//! A trained policy as it leaves training: the actor network, its observation normalisation
//! and what it was trained for (robot, wheel mode, the task configuration), in one
//! safetensors file. `eval`, `play` and `export` read this; it needs no critic, optimiser or
//! rollout storage.

use std::collections::HashMap;
use std::path::Path;

use rand::SeedableRng;
use safetensors::tensor::Dtype;
use uprise_robot::WheelMode;
use uprise_task::TaskConfig;

use crate::checkpoint::{
    err, f32s, load_mlp, meta_field, mlp_tensors, read_tensors, write_tensors, CheckpointError,
    Tensor,
};
use crate::mlp::{Activation, Mlp, MlpCache};
use crate::ppo::Ppo;

/// The `format` metadata of a policy file.
pub const POLICY_FORMAT: &str = "uprise-policy-1";

/// What a policy was trained for.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyMeta {
    /// Built-in robot name or the path of a settings file.
    pub robot: String,
    /// Wheels driven or fixed.
    pub wheels: WheelMode,
    /// The task configuration (observation layout, scales, action scales).
    pub task: TaskConfig,
    /// Training iteration it was saved at.
    pub iteration: usize,
    /// The fingerprint of the robot it was trained on (`Robot::fingerprint`), where the
    /// trainer recorded it: `eval`, `play` and `export` note a robot whose files changed.
    pub robot_fingerprint: Option<String>,
}

/// A deterministic policy: `action = actor((obs - mean) * inv_std)`.
#[derive(Clone, Debug)]
pub struct Policy {
    /// The actor network (observation -> action mean).
    pub actor: Mlp,
    /// Observation mean and `1 / (std + eps)`; empty without normalisation.
    pub obs_mean: Vec<f32>,
    /// See `obs_mean`.
    pub obs_inv_std: Vec<f32>,
    /// What it was trained for.
    pub meta: PolicyMeta,
    cache: MlpCache,
    scratch: Vec<f32>,
}

impl Policy {
    /// The current policy of `ppo` (its mean action and normaliser).
    pub fn from_ppo(ppo: &Ppo, meta: PolicyMeta) -> Policy {
        let (obs_mean, obs_inv_std) = ppo
            .obs_norm
            .as_ref()
            .map(|n| n.affine())
            .unwrap_or_default();
        Policy::new(ppo.actor.clone(), obs_mean, obs_inv_std, meta)
    }

    /// A policy of `actor` with the given normalisation (empty vectors: none).
    pub fn new(actor: Mlp, obs_mean: Vec<f32>, obs_inv_std: Vec<f32>, meta: PolicyMeta) -> Policy {
        let cache = actor.cache(1);
        Policy {
            actor,
            obs_mean,
            obs_inv_std,
            meta,
            cache,
            scratch: Vec::new(),
        }
    }

    /// A policy whose every action is zero (the default pose, wheels still), for tools that
    /// run without a trained policy.
    pub fn zero(num_obs: usize, num_actions: usize, meta: PolicyMeta) -> Policy {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let mut actor = Mlp::new(&[num_obs, num_actions], Activation::Elu, 0.0, &mut rng);
        actor.params.iter_mut().for_each(|p| *p = 0.0);
        Policy::new(actor, Vec::new(), Vec::new(), meta)
    }

    /// Observation entries.
    pub fn num_obs(&self) -> usize {
        self.actor.io().0
    }

    /// Action entries.
    pub fn num_actions(&self) -> usize {
        self.actor.io().1
    }

    /// Mean actions for the `n` observations of `obs` (`[n][num_obs]`) into `out`.
    pub fn act(&mut self, obs: &[f32], n: usize, out: &mut [f32]) {
        let d = self.num_obs();
        if self.cache.capacity() < n {
            self.cache = self.actor.cache(n);
        }
        let x = if self.obs_mean.is_empty() {
            &obs[..n * d]
        } else {
            self.scratch.resize(n * d, 0.0);
            for (r, row) in obs[..n * d].chunks_exact(d).enumerate() {
                for j in 0..d {
                    self.scratch[r * d + j] = (row[j] - self.obs_mean[j]) * self.obs_inv_std[j];
                }
            }
            &self.scratch[..]
        };
        self.actor.forward(x, n, &mut self.cache);
        let na = self.num_actions();
        out[..n * na].copy_from_slice(self.actor.output(&self.cache, n));
    }

    fn tensors(&self) -> Vec<Tensor> {
        let mut t = Vec::new();
        mlp_tensors("actor", &self.actor, &mut t);
        if !self.obs_mean.is_empty() {
            let b = |x: &[f32]| x.iter().flat_map(|v| v.to_le_bytes()).collect();
            let d = self.obs_mean.len();
            t.push(("obs.mean".into(), Dtype::F32, vec![d], b(&self.obs_mean)));
            t.push((
                "obs.inv_std".into(),
                Dtype::F32,
                vec![d],
                b(&self.obs_inv_std),
            ));
        }
        t
    }

    /// Writes the policy to `path` atomically.
    pub fn save(&self, path: &Path) -> Result<(), CheckpointError> {
        let task = toml::to_string(&self.meta.task).map_err(|e| err(path, e.to_string()))?;
        let wheels = match self.meta.wheels {
            WheelMode::Active => "active",
            WheelMode::Fixed => "fixed",
        };
        let mut meta: HashMap<String, String> = [
            ("format", POLICY_FORMAT.to_string()),
            ("robot", self.meta.robot.clone()),
            ("wheels", wheels.to_string()),
            ("iteration", self.meta.iteration.to_string()),
            ("actor_sizes", sizes_text(&self.actor.sizes)),
            ("activation", format!("{:?}", self.actor.activation)),
            ("normalized", (!self.obs_mean.is_empty()).to_string()),
            ("task_config", task),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        if let Some(f) = &self.meta.robot_fingerprint {
            meta.insert("robot_fingerprint".into(), f.clone());
        }
        write_tensors(&self.tensors(), meta, path)
    }

    /// Reads a policy written by [`Policy::save`]; errors name the file and the field.
    pub fn load(path: &Path) -> Result<Policy, CheckpointError> {
        // Metadata first (an empty `want` only parses the file), then the tensors it implies.
        let (_, meta) = read_tensors(path, &[])?;
        let field = |k: &str| meta_field(&meta, path, k);
        if !meta.contains_key("format") && meta.contains_key("adam_steps") {
            return Err(err(
                path,
                "a training checkpoint, not a policy: use policy.safetensors from the same run folder",
            ));
        }
        if field("format")? != POLICY_FORMAT {
            return Err(err(
                path,
                format!(
                    "metadata 'format' is '{}', expected '{POLICY_FORMAT}' (a training checkpoint? use the run's policy.safetensors)",
                    field("format")?
                ),
            ));
        }
        let sizes = parse_sizes(field("actor_sizes")?)
            .ok_or_else(|| err(path, "metadata 'actor_sizes' is malformed"))?;
        let activation = match field("activation")? {
            "Elu" => Activation::Elu,
            "Relu" => Activation::Relu,
            "Tanh" => Activation::Tanh,
            other => {
                return Err(err(
                    path,
                    format!("metadata 'activation': unknown '{other}'"),
                ))
            }
        };
        let wheels = match field("wheels")? {
            "active" => WheelMode::Active,
            "fixed" => WheelMode::Fixed,
            other => return Err(err(path, format!("metadata 'wheels': unknown '{other}'"))),
        };
        let task = TaskConfig::parse(field("task_config")?, "")
            .map_err(|e| err(path, format!("metadata 'task_config': {}", e.message)))?;
        let iteration = field("iteration")?
            .parse()
            .map_err(|_| err(path, "metadata 'iteration' is not a number"))?;
        let normalized = match field("normalized")? {
            "true" => true,
            "false" => false,
            other => {
                return Err(err(
                    path,
                    format!("metadata 'normalized': '{other}', expected true or false"),
                ))
            }
        };
        let meta = PolicyMeta {
            robot: field("robot")?.to_string(),
            wheels,
            task,
            iteration,
            robot_fingerprint: meta.get("robot_fingerprint").cloned(),
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let actor = Mlp::new(&sizes, activation, 1.0, &mut rng);
        let d = sizes[0];
        let mut policy = if normalized {
            Policy::new(actor, vec![0.0; d], vec![1.0; d], meta)
        } else {
            Policy::new(actor, Vec::new(), Vec::new(), meta)
        };
        let (values, _) = read_tensors(path, &policy.tensors())?;
        load_mlp("actor", &mut policy.actor, &values);
        if normalized {
            policy.obs_mean = f32s(&values["obs.mean"]);
            policy.obs_inv_std = f32s(&values["obs.inv_std"]);
        }
        // NaN or infinite tensors (a diverged run's) were refused by `read_tensors`.
        if policy.obs_inv_std.iter().any(|&v| v <= 0.0) {
            return Err(err(
                path,
                "tensor 'obs.inv_std' holds values <= 0 (it is 1 / std)",
            ));
        }
        Ok(policy)
    }
}

fn sizes_text(sizes: &[usize]) -> String {
    sizes
        .iter()
        .map(|s| s.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

fn parse_sizes(text: &str) -> Option<Vec<usize>> {
    let sizes: Vec<usize> = text
        .split(',')
        .map(|s| s.trim().parse().ok())
        .collect::<Option<_>>()?;
    (sizes.len() >= 2 && sizes.iter().all(|&s| s > 0)).then_some(sizes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ppo::PpoConfig;

    fn meta() -> PolicyMeta {
        PolicyMeta {
            robot: "go2w".into(),
            wheels: WheelMode::Fixed,
            task: TaskConfig::default(),
            iteration: 7,
            robot_fingerprint: Some("0123456789abcdef".into()),
        }
    }

    #[test]
    fn saved_policy_acts_like_the_agent_and_bad_files_name_the_problem() {
        let cfg = PpoConfig {
            obs_normalization: true,
            actor_hidden: vec![8, 8],
            critic_hidden: vec![8],
            ..PpoConfig::default()
        };
        let mut ppo = Ppo::new(cfg, 4, 5, 6, 3, 1);
        let obs: Vec<f32> = (0..20)
            .map(|i| (i as f32 * 0.37).sin() * 3.0 + 1.0)
            .collect();
        let critic: Vec<f32> = (0..24).map(|i| (i as f32 * 0.11).cos()).collect();
        let mut a = vec![0.0; 12];
        ppo.act(&obs, &critic, &mut a); // updates the normaliser
        let mut want = vec![0.0; 12];
        ppo.act_mean(&obs, 4, &mut want);
        let dir = std::env::temp_dir().join(format!("uprise-policy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("policy.safetensors");
        Policy::from_ppo(&ppo, meta()).save(&path).unwrap();
        let mut p = Policy::load(&path).unwrap();
        assert_eq!(p.meta, meta());
        assert_eq!((p.num_obs(), p.num_actions()), (5, 3));
        let mut got = vec![0.0; 12];
        p.act(&obs, 4, &mut got);
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-5, "{g} vs {w}");
        }
        assert!(want.iter().any(|x| x.abs() > 1e-6), "a non-trivial policy");

        // A truncated file and a missing one: errors name the file.
        let bytes = std::fs::read(&path).unwrap();
        let cut = dir.join("cut.safetensors");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let e = Policy::load(&cut).unwrap_err().to_string();
        assert!(
            e.contains("cut.safetensors") && e.contains("safetensors"),
            "{e}"
        );
        let e = Policy::load(&dir.join("nope.safetensors"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("nope.safetensors"), "{e}");
        // A flag that is neither true nor false is an error, not "false" (which would drop
        // the normalisation and run the network on raw observations).
        let flag = b"\"normalized\":\"true\"";
        let at = (0..bytes.len() - flag.len())
            .find(|&i| bytes[i..].starts_with(flag))
            .expect("the flag in the header");
        let mut odd = bytes.clone();
        odd[at + 14..at + 18].copy_from_slice(b"yes!");
        let odd_path = dir.join("odd.safetensors");
        std::fs::write(&odd_path, &odd).unwrap();
        let e = Policy::load(&odd_path).unwrap_err().to_string();
        assert!(
            e.contains("odd.safetensors") && e.contains("'normalized': 'yes!'"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn zero_policy_outputs_zeros() {
        let mut p = Policy::zero(4, 2, meta());
        let mut out = vec![1.0; 6];
        p.act(&[0.5; 12], 3, &mut out);
        assert!(out.iter().all(|x| *x == 0.0));
    }
}
