//! The paper's reward (Table I) and its shaping: the episode factor `ed` (Eq. 1) on the task
//! terms, the curriculum weight `cw` (Eq. 3) on the behaviour terms, Eq. 4 for the total.

use glam::DVec3;

use crate::config::RewardConfig;

/// `ed = (a t / T)^k` with `t`, `T` in seconds (our reading of Eq. 1: 0 at the start, 1 at
/// `T / a` = 2 s, 15.6 at 5 s); 1 when the factor is switched off (the paper's baseline).
pub fn episode_factor(cfg: &RewardConfig, t: f64, episode_s: f64) -> f64 {
    if cfg.episode_factor {
        (cfg.ed_a * t / episode_s).powf(cfg.ed_k)
    } else {
        1.0
    }
}

/// Curriculum weight after `resets` updates `cw <- cw^beta`: `cw0^(beta^n)`.
pub fn curriculum_weight(cfg: &RewardConfig, resets: u32) -> f64 {
    cfg.cw0.powf(cfg.cw_beta.powi(resets as i32))
}

/// What the reward reads of one environment at the end of a control step.
#[derive(Clone, Copy, Debug)]
pub struct RewardInputs<'a> {
    /// Leg joint positions minus their defaults (rad).
    pub leg_dev: &'a [f64],
    /// Base height above the ground (m) and the standing height `h*`.
    pub base_height: f64,
    /// Target base height `h*` (m).
    pub target_height: f64,
    /// Gravity direction in the base frame (unit; (0, 0, -1) upright).
    pub gravity_b: DVec3,
    /// Contact force on each collision-penalty body (N).
    pub collision_forces: &'a [DVec3],
    /// Robot weight (N), the unit of the collision forces.
    pub weight: f64,
    /// Whether every wheel touches the ground.
    pub wheels_on_ground: bool,
    /// Leg actions now and at the previous step.
    pub leg_action: &'a [f32],
    /// Leg actions at the previous step.
    pub prev_leg_action: &'a [f32],
    /// Leg joint velocities (rad/s).
    pub leg_vel: &'a [f64],
    /// Leg joint accelerations over the control step (rad/s^2).
    pub leg_acc: &'a [f64],
    /// Leg joint torques (N m).
    pub leg_torque: &'a [f64],
    /// Wheel velocities (rad/s).
    pub wheel_vel: &'a [f64],
}

/// Number of reward terms.
pub const NUM_TERMS: usize = 10;

/// Names of the terms, in [`RewardTerms::as_array`] order.
pub const TERM_NAMES: [&str; NUM_TERMS] = [
    "joint_pos",
    "base_height",
    "base_orientation",
    "support_state",
    "collision",
    "action_rate",
    "joint_vel",
    "torques",
    "joint_acc",
    "wheel_vel",
];

/// Each term with its scale applied, before `ed` and `cw`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RewardTerms {
    /// Stand joint position.
    pub joint_pos: f64,
    /// Base height.
    pub base_height: f64,
    /// Base orientation.
    pub base_orientation: f64,
    /// Support state.
    pub support_state: f64,
    /// Body collision.
    pub collision: f64,
    /// Action rate.
    pub action_rate: f64,
    /// Joint velocity.
    pub joint_vel: f64,
    /// Torques.
    pub torques: f64,
    /// Joint acceleration.
    pub joint_acc: f64,
    /// Wheel velocity.
    pub wheel_vel: f64,
}

impl RewardTerms {
    /// The terms in [`TERM_NAMES`] order.
    pub fn as_array(&self) -> [f64; NUM_TERMS] {
        [
            self.joint_pos,
            self.base_height,
            self.base_orientation,
            self.support_state,
            self.collision,
            self.action_rate,
            self.joint_vel,
            self.torques,
            self.joint_acc,
            self.wheel_vel,
        ]
    }

    /// Every term times `s`.
    pub fn scaled(&self, s: f64) -> RewardTerms {
        let a = self.as_array().map(|x| x * s);
        RewardTerms {
            joint_pos: a[0],
            base_height: a[1],
            base_orientation: a[2],
            support_state: a[3],
            collision: a[4],
            action_rate: a[5],
            joint_vel: a[6],
            torques: a[7],
            joint_acc: a[8],
            wheel_vel: a[9],
        }
    }

    /// Eq. 4: `ed (task) + cw (behaviour) + wheel velocity`.
    pub fn total(&self, ed: f64, cw: f64) -> f64 {
        ed * (self.joint_pos + self.base_height + self.base_orientation + self.support_state)
            + cw * (self.collision
                + self.action_rate
                + self.joint_vel
                + self.torques
                + self.joint_acc)
            + self.wheel_vel
    }
}

fn sum_sq(x: &[f64]) -> f64 {
    x.iter().map(|v| v * v).sum()
}

/// Table I's terms for one environment.
pub fn reward_terms(cfg: &RewardConfig, x: &RewardInputs) -> RewardTerms {
    let n = x.leg_dev.len().max(1) as f64;
    let joint = (-sum_sq(x.leg_dev) / (cfg.sigma_joint_pos * n)).exp();
    let short = (x.target_height - x.base_height).max(0.0);
    let height = (-short * short / cfg.sigma_base_height).exp();
    let orientation = (x.gravity_b - DVec3::Z).length_squared();
    let collision: f64 = x
        .collision_forces
        .iter()
        .map(|f| (*f / x.weight).length_squared())
        .sum();
    let rate: f64 = x
        .leg_action
        .iter()
        .zip(x.prev_leg_action)
        .map(|(a, b)| ((a - b) as f64).powi(2))
        .sum();
    RewardTerms {
        joint_pos: cfg.joint_pos * joint,
        base_height: cfg.base_height * height,
        base_orientation: cfg.base_orientation * orientation,
        support_state: if x.wheels_on_ground {
            cfg.support_state
        } else {
            0.0
        },
        collision: cfg.collision * collision,
        action_rate: cfg.action_rate * rate,
        joint_vel: cfg.joint_vel * sum_sq(x.leg_vel),
        torques: cfg.torques * sum_sq(x.leg_torque),
        joint_acc: cfg.joint_acc * sum_sq(x.leg_acc),
        wheel_vel: cfg.wheel_vel * sum_sq(x.wheel_vel),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_factor_follows_our_reading_of_eq_1() {
        let cfg = RewardConfig::default();
        assert_eq!(episode_factor(&cfg, 0.0, 5.0), 0.0);
        assert!((episode_factor(&cfg, 2.0, 5.0) - 1.0).abs() < 1e-12);
        assert!((episode_factor(&cfg, 5.0, 5.0) - 15.625).abs() < 1e-12);
        let off = RewardConfig {
            episode_factor: false,
            ..cfg
        };
        assert_eq!(episode_factor(&off, 0.7, 5.0), 1.0);
    }

    #[test]
    fn curriculum_weight_rises_as_cw_to_the_beta() {
        let cfg = RewardConfig::default();
        let mut cw: f64 = 0.3;
        for n in 0..200 {
            assert!((curriculum_weight(&cfg, n) - cw).abs() < 1e-12, "n = {n}");
            cw = cw.powf(0.968);
        }
        assert!(curriculum_weight(&cfg, 200) > 0.99);
    }

    #[test]
    fn each_term_matches_a_hand_computed_value() {
        let cfg = RewardConfig::default();
        let dev = [0.1, -0.2, 0.0, 0.3];
        let forces = [DVec3::new(0.0, 0.0, 98.1), DVec3::new(19.62, 0.0, 0.0)];
        let x = RewardInputs {
            leg_dev: &dev,
            base_height: 0.30,
            target_height: 0.40,
            gravity_b: DVec3::new(0.0, 0.6, -0.8),
            collision_forces: &forces,
            weight: 196.2,
            wheels_on_ground: true,
            leg_action: &[0.5, -0.5, 1.0, 0.0],
            prev_leg_action: &[0.0, 0.0, 0.5, 0.0],
            leg_vel: &[1.0, -2.0, 0.0, 0.5],
            leg_acc: &[10.0, 0.0, -20.0, 0.0],
            leg_torque: &[5.0, -3.0, 0.0, 1.0],
            wheel_vel: &[3.0, -4.0],
        };
        let t = reward_terms(&cfg, &x);
        // exp(-(0.01 + 0.04 + 0.09) / (0.5 * 4)) = exp(-0.07)
        assert!((t.joint_pos - 42.0 * (-0.07f64).exp()).abs() < 1e-12);
        // exp(-0.1^2 / 0.05) = exp(-0.2)
        assert!((t.base_height - 120.0 * (-0.2f64).exp()).abs() < 1e-12);
        // |(0, 0.6, -1.8)|^2 = 0.36 + 3.24 = 3.6
        assert!((t.base_orientation - 50.0 * 3.6).abs() < 1e-12);
        assert_eq!(t.support_state, 10.0);
        // (0.5)^2 + (0.1)^2 = 0.26 robot weights squared
        assert!((t.collision - -5e-2 * 0.26).abs() < 1e-12);
        // 0.25 + 0.25 + 0.25 = 0.75
        assert!((t.action_rate - -1e-2 * 0.75).abs() < 1e-7);
        assert!((t.joint_vel - -2e-2 * 5.25).abs() < 1e-12);
        assert!((t.torques - -2.5e-5 * 35.0).abs() < 1e-15);
        assert!((t.joint_acc - -2.5e-7 * 500.0).abs() < 1e-15);
        assert!((t.wheel_vel - -2e-2 * 25.0).abs() < 1e-12);
        // Upright is rewarded most, upside down least.
        let up = RewardInputs {
            gravity_b: DVec3::new(0.0, 0.0, -1.0),
            ..x
        };
        let down = RewardInputs {
            gravity_b: DVec3::new(0.0, 0.0, 1.0),
            ..x
        };
        assert_eq!(reward_terms(&cfg, &up).base_orientation, 200.0);
        assert_eq!(reward_terms(&cfg, &down).base_orientation, 0.0);
        // Eq. 4.
        let (ed, cw) = (1.5, 0.4);
        let want = ed * (t.joint_pos + t.base_height + t.base_orientation + t.support_state)
            + cw * (t.collision + t.action_rate + t.joint_vel + t.torques + t.joint_acc)
            + t.wheel_vel;
        assert!((t.total(ed, cw) - want).abs() < 1e-9);
    }
}
