//! Actuators against analytic results: a motor with a torque-speed line spins a flywheel up
//! along the line's exponential and never past the velocity limit.

mod scenes;

use glam::{DMat3, DVec3};
use scenes::*;
use uprise_sim::model::{Actuator, DofProps, JointKind, Model, Options, WORLD};
use uprise_sim::spatial::RigidInertia;
use uprise_sim::{step, Data, Plane};

const INERTIA: f64 = 0.5;
const EFFORT: f64 = 10.0;
const VLIMIT: f64 = 8.0;

/// A flywheel on a vertical axis (gravity does no work on it), no damping.
fn flywheel(saturation: f64, actuator: Actuator) -> Model {
    let base = body(
        "base",
        WORLD,
        JointKind::Fixed,
        DVec3::ZERO,
        RigidInertia::default(),
    );
    let mut wheel = body(
        "wheel",
        0,
        JointKind::Revolute { axis: DVec3::Z },
        DVec3::ZERO,
        RigidInertia::from_com(
            1.0,
            DVec3::ZERO,
            DMat3::from_diagonal(DVec3::new(0.3, 0.3, INERTIA)),
        ),
    );
    wheel.dof = DofProps {
        effort: EFFORT,
        velocity: VLIMIT,
        saturation,
        ..DofProps::default()
    };
    let mut model = Model::new(vec![base, wheel], vec![], Options::default());
    model.dof_actuator[0] = actuator;
    model
}

#[test]
fn torque_range_follows_the_line_and_brakes_at_full_effort() {
    let p = DofProps {
        effort: EFFORT,
        velocity: VLIMIT,
        saturation: 12.0,
        ..DofProps::default()
    };
    // Stall: the effort limit caps the line's 12 N m.
    assert_eq!(p.torque_range(0.0), (-EFFORT, EFFORT));
    // Half speed forward: 12 (1 - 0.5) = 6 pushing on, the full effort braking.
    assert_eq!(p.torque_range(4.0), (-EFFORT, 6.0));
    // At and past the limit nothing pushes further; braking stays available.
    assert_eq!(p.torque_range(VLIMIT), (-EFFORT, 0.0));
    assert_eq!(p.torque_range(2.0 * VLIMIT), (-EFFORT, 0.0));
    assert_eq!(p.torque_range(-4.0), (-6.0, EFFORT));
    // No line: the effort limit at any speed.
    let off = DofProps {
        saturation: f64::INFINITY,
        ..p
    };
    assert_eq!(off.torque_range(100.0), (-EFFORT, EFFORT));
}

/// Speed of the flywheel at each step under a constant command.
fn spin_up(model: &Model, ctrl: f64, steps: usize) -> (Vec<f64>, Vec<f64>) {
    let mut data = Data::new(model);
    data.ctrl[0] = ctrl;
    let (mut speeds, mut torques) = (Vec::new(), Vec::new());
    for _ in 0..steps {
        step(model, &mut data, &Plane::flat());
        speeds.push(data.qvel[0]);
        torques.push(data.qfrc_actuator[0]);
    }
    (speeds, torques)
}

#[test]
fn motor_spins_up_along_its_line_and_stops_at_the_velocity_limit() {
    // I dw/dt = sat (1 - w / vmax): w(t) = vmax (1 - exp(-t / tau)), tau = I vmax / sat.
    let sat = EFFORT;
    let tau = INERTIA * VLIMIT / sat;
    let dt = Options::default().dt;
    for actuator in [
        Actuator::Torque,
        Actuator::Position { kp: 1.0e4, kd: 1.0 },
        Actuator::Velocity { kd: 1.0e3 },
    ] {
        // Commands far beyond what the motor can give: a torque, a target angle, a speed.
        let ctrl = match actuator {
            Actuator::Position { .. } => 1.0e3,
            _ => 1.0e2,
        };
        let model = flywheel(sat, actuator);
        let steps = (5.0 * tau / dt) as usize;
        let (speeds, torques) = spin_up(&model, ctrl, steps);
        for (k, &w) in speeds.iter().enumerate() {
            let t = (k + 1) as f64 * dt;
            let analytic = VLIMIT * (1.0 - (-t / tau).exp());
            assert!(
                (w - analytic).abs() <= 0.01 * analytic,
                "{actuator:?}: w({t:.3}) = {w}, analytic {analytic}"
            );
            assert!(w < VLIMIT, "{actuator:?}: {w} past the limit {VLIMIT}");
            // The readout is the line at the step's starting speed.
            let w0 = if k == 0 { 0.0 } else { speeds[k - 1] };
            let line = sat * (1.0 - w0 / VLIMIT);
            assert!(
                (torques[k] - line).abs() <= 1e-9 * sat,
                "{actuator:?}: torque {} at {w0} rad/s, line {line}",
                torques[k]
            );
        }
        assert!(speeds[steps - 1] > 0.99 * VLIMIT);
    }
    // Without the line the same motor accelerates at effort / I, through the limit.
    let model = flywheel(f64::INFINITY, Actuator::Torque);
    let (speeds, _) = spin_up(&model, 1.0e2, 200);
    let expected = EFFORT / INERTIA * 200.0 * dt;
    assert!((speeds[199] - expected).abs() < 1e-9 * expected);
    assert!(speeds[199] > 2.0 * VLIMIT);
}
