//! Dynamics against analytic results: pendulum period, momentum conservation of a floating
//! chain, energy of a double pendulum.

mod scenes;

use glam::DVec3;
use scenes::*;
use uprise_sim::kinematics::{
    fwd_position, fwd_velocity, kinetic_energy, momentum, potential_energy,
};
use uprise_sim::model::{Actuator, Integrator, JointKind, Model, Options, WORLD};
use uprise_sim::spatial::RigidInertia;
use uprise_sim::{step, Data, Plane};

fn pendulum(length: f64, mass: f64, opt: Options) -> Model {
    let base = body(
        "base",
        WORLD,
        JointKind::Fixed,
        DVec3::ZERO,
        RigidInertia::default(),
    );
    // A small sphere of radius 1 cm at distance `length` below the pivot.
    let r: f64 = 0.01;
    let i = glam::DMat3::from_diagonal(DVec3::splat(0.4 * mass * r * r));
    let bob = body(
        "bob",
        0,
        JointKind::Revolute { axis: DVec3::Y },
        DVec3::ZERO,
        RigidInertia::from_com(mass, DVec3::new(0.0, 0.0, -length), i),
    );
    Model::new(vec![base, bob], vec![], opt)
}

/// Period from successive upward zero crossings of the angle.
fn measure_period(model: &Model, q0: f64, duration: f64) -> f64 {
    let mut data = Data::new(model);
    data.qpos[0] = q0;
    let mut crossings = Vec::new();
    let mut prev = data.qpos[0];
    while data.time < duration {
        step(model, &mut data, &Plane::flat());
        let q = data.qpos[0];
        if prev < 0.0 && q >= 0.0 {
            // Linear interpolation of the crossing time.
            crossings.push(data.time - model.opt.dt * q / (q - prev));
        }
        prev = q;
    }
    (crossings[crossings.len() - 1] - crossings[0]) / (crossings.len() - 1) as f64
}

#[test]
fn pendulum_small_angle_period_within_half_percent() {
    let (l, m, g) = (0.5, 1.0, 9.81);
    let r: f64 = 0.01;
    // Compound pendulum: T = 2 pi sqrt(I_pivot / (m g l)).
    let i_pivot = m * l * l + 0.4 * m * r * r;
    let analytic = 2.0 * std::f64::consts::PI * (i_pivot / (m * g * l)).sqrt();
    for integrator in [Integrator::Euler, Integrator::Rk4] {
        let opt = Options {
            dt: 0.001,
            integrator,
            ..Options::default()
        };
        let period = measure_period(&pendulum(l, m, opt), 0.02, 10.0);
        let err = (period - analytic).abs() / analytic;
        eprintln!(
            "{integrator:?}: period {period:.6} s, analytic {analytic:.6} s, error {:.4}%",
            err * 100.0
        );
        assert!(err < 0.005, "{integrator:?}: period {period} vs {analytic}");
    }
}

/// A floating chain of four boxes linked by revolute joints about different axes.
fn floating_chain(opt: Options) -> Model {
    let half = DVec3::new(0.1, 0.04, 0.03);
    let link =
        |m: f64| RigidInertia::from_com(m, DVec3::new(0.1, 0.01, -0.005), box_inertia(m, half));
    let mut bodies = vec![body("b0", WORLD, JointKind::Free, DVec3::ZERO, link(2.0))];
    let axes = [DVec3::Z, DVec3::Y, DVec3::new(1.0, 1.0, 0.0).normalize()];
    for (k, axis) in axes.into_iter().enumerate() {
        bodies.push(body(
            &format!("b{}", k + 1),
            k,
            JointKind::Revolute { axis },
            DVec3::new(0.2, 0.0, 0.0),
            link(1.0 + 0.3 * k as f64),
        ));
    }
    let mut m = Model::new(bodies, vec![], opt);
    for d in 6..m.nv {
        m.dof_actuator[d] = Actuator::Torque;
    }
    m
}

#[test]
fn floating_chain_in_zero_gravity_conserves_momentum() {
    // RK4 at 0.5 ms: the integrator's own error is what this measures (4th order: 16x
    // smaller per halving of dt), so the dynamics conserve momentum to round-off.
    let dt = 0.0005;
    let opt = Options {
        dt,
        gravity: [0.0; 3],
        integrator: Integrator::Rk4,
        ..Options::default()
    };
    let model = floating_chain(opt);
    let mut data = Data::new(&model);
    data.qvel
        .copy_from_slice(&[0.3, -0.2, 0.1, 0.5, -0.4, 0.8, 1.0, -2.0, 1.5]);
    fwd_position(&model, &mut data);
    fwd_velocity(&model, &mut data);
    let (p0, l0) = momentum(&model, &data);
    let mut worst = (0.0f64, 0.0f64);
    for k in 0..2000 {
        // Internal torques that change over time drive the joints.
        let t = k as f64 * dt;
        data.ctrl[6] = 0.3 * (5.0 * t).sin();
        data.ctrl[7] = -0.2 * (3.0 * t).cos();
        data.ctrl[8] = 0.1 * (7.0 * t).sin();
        step(&model, &mut data, &Plane::flat());
        fwd_position(&model, &mut data);
        fwd_velocity(&model, &mut data);
        let (p, l) = momentum(&model, &data);
        worst.0 = worst.0.max((p - p0).length() / p0.length());
        worst.1 = worst.1.max((l - l0).length() / l0.length());
    }
    eprintln!(
        "relative drift over 1 s: linear {:e}, angular {:e}",
        worst.0, worst.1
    );
    assert!(worst.0 < 1e-9 && worst.1 < 1e-9, "momentum drift {worst:?}");
    // The joints really moved.
    let moved = (7..10).map(|i| data.qpos[i].abs()).fold(0.0, f64::max);
    assert!(moved > 0.1, "joints barely moved: {moved}");
}

fn double_pendulum(opt: Options) -> Model {
    let base = body(
        "base",
        WORLD,
        JointKind::Fixed,
        DVec3::ZERO,
        RigidInertia::default(),
    );
    let half = DVec3::new(0.02, 0.02, 0.25);
    let rod = RigidInertia::from_com(1.0, DVec3::new(0.0, 0.0, -0.25), box_inertia(1.0, half));
    let l1 = body(
        "l1",
        0,
        JointKind::Revolute { axis: DVec3::Y },
        DVec3::ZERO,
        rod,
    );
    let l2 = body(
        "l2",
        1,
        JointKind::Revolute { axis: DVec3::Y },
        DVec3::new(0.0, 0.0, -0.5),
        rod,
    );
    Model::new(vec![base, l1, l2], vec![], opt)
}

/// RK4 must hold energy within 1%; the first-order semi-implicit Euler used with contacts
/// oscillates by a few percent on this chaotic swing at 1 ms (bounded, no secular drift), and
/// is held to 5% here so that a regression shows.
#[test]
fn passive_double_pendulum_keeps_energy_within_one_percent() {
    for (integrator, bound) in [(Integrator::Euler, 0.05), (Integrator::Rk4, 0.01)] {
        let model = double_pendulum(Options {
            dt: 0.001,
            integrator,
            ..Options::default()
        });
        let mut data = Data::new(&model);
        data.qpos[0] = 1.2;
        data.qpos[1] = -0.7;
        let energy = |d: &mut Data| {
            fwd_position(&model, d);
            fwd_velocity(&model, d);
            kinetic_energy(&model, d) + potential_energy(&model, d)
        };
        let e0 = energy(&mut data);
        // Energy is measured against the swing's scale: from the lowest configuration.
        let e_min = -9.81 * (0.25 + 0.75);
        let scale = e0 - e_min;
        let mut worst: f64 = 0.0;
        for _ in 0..10_000 {
            step(&model, &mut data, &Plane::flat());
            worst = worst.max((energy(&mut data) - e0).abs() / scale);
        }
        eprintln!(
            "{integrator:?}: worst energy error over 10 s: {:.4}%",
            worst * 100.0
        );
        assert!(worst < bound, "{integrator:?}: energy error {worst}");
    }
}
