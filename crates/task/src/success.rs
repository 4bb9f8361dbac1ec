//! The paper's recovery criterion, evaluated at an episode's final step.

use glam::DVec3;

use crate::config::SuccessConfig;

/// Flat ground (Sec. IV-B): base height above `success_height`, every leg joint within
/// `joint_deviation` of its default, the fastest leg joint below `joint_speed` (wheels
/// excluded). Terrain variant (Sec. IV-E): joint deviation as above and the projected-gravity
/// error `sum_i |g_i - (0, 0, -1)_i|` below `gravity_error`.
pub fn recovered(
    cfg: &SuccessConfig,
    success_height: f64,
    base_height: f64,
    leg_dev: &[f64],
    leg_vel: &[f64],
    gravity_b: DVec3,
    terrain: bool,
) -> bool {
    let joints_home = leg_dev.iter().all(|d| d.abs() <= cfg.joint_deviation);
    if terrain {
        let err = gravity_b - DVec3::new(0.0, 0.0, -1.0);
        joints_home && err.x.abs() + err.y.abs() + err.z.abs() < cfg.gravity_error
    } else {
        let still = leg_vel.iter().all(|v| v.abs() < cfg.joint_speed);
        base_height > success_height && joints_home && still
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_way_to_fail_fails() {
        let cfg = SuccessConfig::default();
        let up = DVec3::new(0.0, 0.0, -1.0);
        let dev = [0.1, -0.2, 0.3];
        let vel = [0.01, -0.05, 0.0];
        assert!(recovered(&cfg, 0.3, 0.35, &dev, &vel, up, false));
        assert!(
            !recovered(&cfg, 0.3, 0.29, &dev, &vel, up, false),
            "too low"
        );
        assert!(
            !recovered(&cfg, 0.3, 0.35, &[0.1, 0.6, 0.0], &vel, up, false),
            "a joint 0.6 rad off"
        );
        assert!(
            !recovered(&cfg, 0.3, 0.35, &dev, &[0.0, 0.2, 0.0], up, false),
            "a joint still moving"
        );
        // Terrain variant ignores height and speed but tests orientation.
        assert!(recovered(&cfg, 0.3, 0.1, &dev, &[1.0, 0.0, 0.0], up, true));
        let tilted = DVec3::new(0.1, 0.0, -0.995);
        assert!(
            !recovered(&cfg, 0.3, 0.35, &dev, &vel, tilted, true),
            "tilted"
        );
        assert!(
            !recovered(&cfg, 0.3, 0.35, &[0.7, 0.0, 0.0], &vel, up, true),
            "joint off on terrain"
        );
    }
}
