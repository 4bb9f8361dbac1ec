//! Every number of the recovery task, with the paper's values as defaults (Sec. III, IV-A).
//! Loadable from TOML; unknown keys are errors.

use std::path::Path;

use serde::{Deserialize, Serialize};

/// Episode timing and the fall that starts each episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeConfig {
    /// Control period (s): 50 Hz.
    pub control_dt: f64,
    /// Physics steps per control step (physics dt 5 ms).
    pub substeps: usize,
    /// Episode length (s); every episode ends by timeout.
    pub episode_s: f64,
    /// Drop height of the base (m).
    pub drop_height: f64,
    /// Zero-torque fall before the episode starts (s).
    pub drop_s: f64,
    /// The fall goes on past `drop_s` until the base is at rest (speed below 0.05 m/s), up to
    /// this long (s): a few limp robots are still folding at 2 s.
    pub drop_max_s: f64,
    /// Episodes each pre-dropped fall starts (each with its own randomisation, noise and
    /// curriculum weight) before its pool slot is dropped again. Every start is still a draw
    /// from the fall distribution; 1 drops anew for every episode. The drop is 400-1200
    /// physics steps against an episode's 1000, so reuse buys most of the reset cost back.
    pub fall_reuse: usize,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        EpisodeConfig {
            control_dt: 0.02,
            substeps: 4,
            episode_s: 5.0,
            drop_height: 1.1,
            drop_s: 2.0,
            drop_max_s: 6.0,
            fall_reuse: 4,
        }
    }
}

/// Actor observation: terms, history, noise and scales.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObservationConfig {
    /// Include the base linear velocity (the paper lists it; a public deployment omits it).
    pub base_lin_vel: bool,
    /// Past readings kept besides the current one.
    pub history: usize,
    /// Spacing of the readings (s); the paper samples every 0.01 s.
    pub history_spacing_s: f64,
    /// Noise std of the base angular velocity (rad/s, before scaling).
    pub noise_ang_vel: f64,
    /// Noise std of the base linear velocity (m/s).
    pub noise_lin_vel: f64,
    /// Noise std of the projected gravity.
    pub noise_gravity: f64,
    /// Noise std of the leg joint velocities (rad/s).
    pub noise_joint_vel: f64,
    /// Noise std of the wheel velocities (rad/s).
    pub noise_wheel_vel: f64,
    /// Scale of the angular velocity.
    pub scale_ang_vel: f64,
    /// Scale of the linear velocity.
    pub scale_lin_vel: f64,
    /// Scale of joint and wheel velocities.
    pub scale_joint_vel: f64,
    /// Scale of contact forces in the critic's observation (1 / N).
    pub scale_contact_force: f64,
    /// The actor sees its previous action (the paper's list). Off, the actor's observation
    /// ends with the readings; the critic keeps the term.
    pub previous_action: bool,
    /// Show the policy's mean action as the "previous action" term during training, not the
    /// sampled action that was applied (the paper and legged_gym show the applied one). A
    /// deployed policy acts with its mean, so this makes the training-time loop of the mean
    /// through its own last output the deployed one. Evaluation is the same either way.
    pub mean_previous_action: bool,
}

impl Default for ObservationConfig {
    fn default() -> Self {
        // Noise levels and scales as in legged_gym / Isaac Lab locomotion configs, with the
        // paper's emphasis: velocities noisier, joint positions and the last action clean.
        ObservationConfig {
            base_lin_vel: true,
            history: 1,
            history_spacing_s: 0.01,
            noise_ang_vel: 0.2,
            noise_lin_vel: 0.1,
            noise_gravity: 0.05,
            noise_joint_vel: 1.5,
            noise_wheel_vel: 1.5,
            scale_ang_vel: 0.25,
            scale_lin_vel: 2.0,
            scale_joint_vel: 0.05,
            scale_contact_force: 0.01,
            previous_action: true,
            mean_previous_action: false,
        }
    }
}

/// Reward scales (Table I) and shaping (Eq. 1-4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// Stand joint position, `exp(-sum (q* - q)^2 / (sigma_p N_j))`.
    pub joint_pos: f64,
    /// `sigma_p` of the joint-position kernel (rad^2).
    pub sigma_joint_pos: f64,
    /// Base height, `exp(-max(h* - h, 0)^2 / sigma_h)`.
    pub base_height: f64,
    /// `sigma_h` of the base-height kernel (m^2).
    pub sigma_base_height: f64,
    /// Base orientation `|g_b - e_z|^2`: 4 upright, 0 upside down, so a positive scale
    /// rewards being upright.
    pub base_orientation: f64,
    /// Support state: all wheels on the ground (not in Table I; the paper names it without
    /// a scale). Weighted by `ed` like the task terms, since it rewards the final posture.
    pub support_state: f64,
    /// Body collision, `sum_b |f_b|^2` over the collision bodies, forces in robot weights.
    pub collision: f64,
    /// Action rate `sum (a_t - a_{t-1})^2`, wheels excluded.
    pub action_rate: f64,
    /// Joint velocity `sum qd^2` (legs).
    pub joint_vel: f64,
    /// Torques `sum tau^2` (legs).
    pub torques: f64,
    /// Joint acceleration `sum qdd^2` (legs).
    pub joint_acc: f64,
    /// Wheel velocity `sum qd_w^2`, unweighted.
    pub wheel_vel: f64,
    /// Multiply every term by the control period, as Isaac Lab's reward manager does (the
    /// paper's framework): Table I's scales are then rates per second.
    pub dt_scaled: bool,
    /// Episode factor on (the paper's ED) or off (its baseline: ed = 1).
    pub episode_factor: bool,
    /// `a` of `ed = (a t / T)^k` (seconds): T/2 of the 5 s episode. It does not follow
    /// `episode.episode_s`: a longer episode needs its own `a`.
    pub ed_a: f64,
    /// `k` of `ed = (a t / T)^k`.
    pub ed_k: f64,
    /// Initial curriculum weight.
    pub cw0: f64,
    /// Curriculum progress rate: `cw <- cw^beta` before each reset.
    pub cw_beta: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig {
            joint_pos: 42.0,
            sigma_joint_pos: 0.5,
            base_height: 120.0,
            sigma_base_height: 0.05,
            base_orientation: 50.0,
            support_state: 10.0,
            collision: -5e-2,
            action_rate: -1e-2,
            joint_vel: -2e-2,
            torques: -2.5e-5,
            joint_acc: -2.5e-7,
            wheel_vel: -2e-2,
            dt_scaled: true,
            episode_factor: true,
            ed_a: 2.5,
            ed_k: 3.0,
            cw0: 0.3,
            cw_beta: 0.968,
        }
    }
}

/// Domain randomisation, drawn per episode (Sec. IV-A).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RandomizationConfig {
    /// Randomise at all.
    pub enabled: bool,
    /// Base mass offset, uniform in +-this (kg).
    pub base_mass: f64,
    /// Link mass scale, uniform in 1 +- this.
    pub link_mass: f64,
    /// Friction coefficient range.
    pub friction: [f64; 2],
    /// PD stiffness offset, uniform in +-this (N m / rad).
    pub kp: f64,
    /// PD damping offset, uniform in +-this (N m s / rad).
    pub kd: f64,
    /// Action noise std during training.
    pub action_noise: f64,
}

impl Default for RandomizationConfig {
    fn default() -> Self {
        RandomizationConfig {
            enabled: true,
            base_mass: 5.0,
            link_mass: 0.1,
            friction: [0.7, 1.3],
            kp: 1.0,
            kd: 0.1,
            action_noise: 0.02,
        }
    }
}

/// Success criterion at the final step (Sec. IV-B, IV-E).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SuccessConfig {
    /// Every leg joint within this of its default (rad).
    pub joint_deviation: f64,
    /// Maximum leg joint speed (rad/s), wheels excluded.
    pub joint_speed: f64,
    /// Terrain variant: `sum |g_b - (0, 0, -1)|` below this (replaces the height test).
    pub gravity_error: f64,
}

impl Default for SuccessConfig {
    fn default() -> Self {
        SuccessConfig {
            joint_deviation: 0.5,
            joint_speed: 0.1,
            gravity_error: 0.1,
        }
    }
}

/// The whole task configuration.
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskConfig {
    /// Episode timing and the fall.
    pub episode: EpisodeConfig,
    /// Actor and critic observations.
    pub observation: ObservationConfig,
    /// Rewards and shaping.
    pub reward: RewardConfig,
    /// Domain randomisation.
    pub randomization: RandomizationConfig,
    /// Success criterion.
    pub success: SuccessConfig,
}

/// A configuration that could not be read.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {message}")]
pub struct ConfigError {
    /// The file.
    pub file: String,
    /// What is wrong (toml names the key).
    pub message: String,
}

/// `Err("key: must be RULE (got VALUE)")` unless `ok`.
pub fn require(ok: bool, key: &str, rule: &str, value: impl std::fmt::Debug) -> Result<(), String> {
    if ok {
        Ok(())
    } else {
        Err(format!("{key}: must be {rule} (got {value:?})"))
    }
}

/// Longest episode or fall, in control steps or physics steps: past this a typo (a time in
/// milliseconds, say) would allocate or run for hours before anyone sees it.
const MAX_STEPS: f64 = 1e6;

impl TaskConfig {
    /// Checks every number for the range the task can run with; the error names the key
    /// (as in the TOML, under `task.`).
    pub fn validate(&self) -> Result<(), String> {
        let (e, o, r, d, s) = (
            &self.episode,
            &self.observation,
            &self.reward,
            &self.randomization,
            &self.success,
        );
        let positive = [
            ("episode.control_dt", e.control_dt),
            ("episode.episode_s", e.episode_s),
            ("episode.drop_height", e.drop_height),
            ("reward.sigma_joint_pos", r.sigma_joint_pos),
            ("reward.sigma_base_height", r.sigma_base_height),
            ("reward.ed_a", r.ed_a),
            ("reward.cw0", r.cw0),
            ("reward.cw_beta", r.cw_beta),
            ("success.joint_deviation", s.joint_deviation),
            ("success.joint_speed", s.joint_speed),
            ("success.gravity_error", s.gravity_error),
        ];
        let nonnegative = [
            ("episode.drop_s", e.drop_s),
            ("episode.drop_max_s", e.drop_max_s),
            ("observation.history_spacing_s", o.history_spacing_s),
            ("observation.noise_ang_vel", o.noise_ang_vel),
            ("observation.noise_lin_vel", o.noise_lin_vel),
            ("observation.noise_gravity", o.noise_gravity),
            ("observation.noise_joint_vel", o.noise_joint_vel),
            ("observation.noise_wheel_vel", o.noise_wheel_vel),
            ("randomization.base_mass", d.base_mass),
            ("randomization.link_mass", d.link_mass),
            ("randomization.friction", d.friction[0]),
            ("randomization.kp", d.kp),
            ("randomization.kd", d.kd),
            ("randomization.action_noise", d.action_noise),
            // A negative power would make ed infinite at the episode's start.
            ("reward.ed_k", r.ed_k),
        ];
        let finite = [
            ("observation.scale_ang_vel", o.scale_ang_vel),
            ("observation.scale_lin_vel", o.scale_lin_vel),
            ("observation.scale_joint_vel", o.scale_joint_vel),
            ("observation.scale_contact_force", o.scale_contact_force),
            ("reward.joint_pos", r.joint_pos),
            ("reward.base_height", r.base_height),
            ("reward.base_orientation", r.base_orientation),
            ("reward.support_state", r.support_state),
            ("reward.collision", r.collision),
            ("reward.action_rate", r.action_rate),
            ("reward.joint_vel", r.joint_vel),
            ("reward.torques", r.torques),
            ("reward.joint_acc", r.joint_acc),
            ("reward.wheel_vel", r.wheel_vel),
            ("randomization.friction", d.friction[1]),
        ];
        let key = |k: &str| format!("task.{k}");
        // `!(v > 0)` rather than `v <= 0`, so that NaN fails too.
        for (k, v) in positive {
            require(v > 0.0 && v.is_finite(), &key(k), "> 0", v)?;
        }
        for (k, v) in nonnegative {
            require(v >= 0.0 && v.is_finite(), &key(k), ">= 0", v)?;
        }
        for (k, v) in finite {
            require(v.is_finite(), &key(k), "finite", v)?;
        }
        // Whole control periods: a rounded length would not be the one asked for (ED's
        // `T`, the time the success test is read at).
        let steps = e.episode_s / e.control_dt;
        require(
            (1.0..=MAX_STEPS).contains(&steps.round()) && (steps - steps.round()).abs() < 1e-6,
            "task.episode.episode_s",
            "a whole number of control periods (task.episode.control_dt), 1 to 1e6 of them",
            e.episode_s,
        )?;
        require(
            e.drop_max_s >= e.drop_s,
            "task.episode.drop_max_s",
            ">= task.episode.drop_s",
            e.drop_max_s,
        )?;
        require(
            e.drop_max_s / e.control_dt * e.substeps as f64 <= MAX_STEPS,
            "task.episode.drop_max_s",
            "at most 1e6 physics steps",
            e.drop_max_s,
        )?;
        require(e.substeps >= 1, "task.episode.substeps", ">= 1", e.substeps)?;
        // The simulator's step is fixed; the control period must be whole steps of it.
        let dt = uprise_sim::model::Options::default().dt;
        require(
            (e.control_dt - e.substeps as f64 * dt).abs() < 1e-9,
            "task.episode.control_dt",
            &format!("task.episode.substeps x the physics step ({dt} s)"),
            e.control_dt,
        )?;
        // Readings are taken every `k` physics steps of each control period (0: every one).
        let k = (o.history_spacing_s / dt).round();
        require(
            o.history_spacing_s == 0.0
                || ((o.history_spacing_s - k * dt).abs() < 1e-9
                    && k >= 1.0
                    && e.substeps % k as usize == 0),
            "task.observation.history_spacing_s",
            &format!(
                "0 or a multiple of the physics step ({dt} s) that divides task.episode.control_dt"
            ),
            o.history_spacing_s,
        )?;
        // Higher, the robot would still be falling when the episode starts.
        require(
            e.drop_height <= 100.0,
            "task.episode.drop_height",
            "in (0, 100] (m)",
            e.drop_height,
        )?;
        require(
            e.fall_reuse >= 1,
            "task.episode.fall_reuse",
            ">= 1",
            e.fall_reuse,
        )?;
        require(
            o.history <= 1000,
            "task.observation.history",
            "at most 1000",
            o.history,
        )?;
        require(r.cw0 <= 1.0, "task.reward.cw0", "in (0, 1]", r.cw0)?;
        require(
            r.cw_beta <= 1.0,
            "task.reward.cw_beta",
            "in (0, 1]",
            r.cw_beta,
        )?;
        require(
            d.link_mass < 1.0,
            "task.randomization.link_mass",
            "in [0, 1)",
            d.link_mass,
        )?;
        require(
            d.friction[0] <= d.friction[1],
            "task.randomization.friction",
            "[low, high] with 0 <= low <= high",
            d.friction,
        )?;
        Ok(())
    }

    /// Control steps per episode (250).
    pub fn episode_steps(&self) -> usize {
        (self.episode.episode_s / self.episode.control_dt).round() as usize
    }

    /// Parses TOML text; `file` names the source in errors.
    pub fn parse(text: &str, file: &str) -> Result<TaskConfig, ConfigError> {
        let error = |message: String| ConfigError {
            file: file.into(),
            message,
        };
        let cfg: TaskConfig = serde_path_to_error::deserialize(toml::Deserializer::new(text))
            .map_err(|e| {
                let line = e
                    .inner()
                    .span()
                    .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
                let at = line.map(|l| format!(" (line {l})")).unwrap_or_default();
                error(format!(
                    "{}: {}{at}",
                    e.path(),
                    uprise_robot::settings::plain_types(e.inner().message())
                ))
            })?;
        cfg.validate().map_err(error)?;
        Ok(cfg)
    }

    /// Reads a TOML file.
    pub fn load(path: &Path) -> Result<TaskConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            file: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::parse(&text, &path.display().to_string())
    }
}
