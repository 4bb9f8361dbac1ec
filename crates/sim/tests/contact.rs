//! Contacts and friction against analytic expectations.

mod scenes;

use glam::{DQuat, DVec3};
use scenes::*;
use uprise_sim::model::{
    set_free_pose, Actuator, BodySpec, DofProps, Geom, JointKind, Model, Options, Shape, WORLD,
};
use uprise_sim::spatial::RigidInertia;
use uprise_sim::{step, Data, Ground, Plane};

/// Lowest signed distance of the box's corners to `ground` (negative: penetration).
fn min_corner_gap(data: &Data, half: DVec3, ground: &Plane) -> f64 {
    let mut g = f64::INFINITY;
    for k in 0..8 {
        let s = DVec3::new(
            if k & 1 == 0 { -1.0 } else { 1.0 },
            if k & 2 == 0 { -1.0 } else { 1.0 },
            if k & 4 == 0 { -1.0 } else { 1.0 },
        );
        let p = data.xpos[0] + data.xrot[0] * (s * half);
        let (h, n) = ground.height_normal(p.x, p.y);
        g = g.min((p.z - h) * n.z);
    }
    g
}

#[test]
fn box_comes_to_rest_without_penetration_or_drift() {
    let half = DVec3::new(0.1, 0.15, 0.05);
    let model = free_box(1.0, half, Options::default());
    let ground = Plane::flat();
    let mut data = Data::new(&model);
    // Dropped from 10 cm with a small tilt.
    set_free_pose(
        &mut data.qpos,
        DVec3::new(0.0, 0.0, 0.15),
        DQuat::from_rotation_x(0.05),
    );
    let mut worst_pen: f64 = 0.0;
    while data.time < 1.0 {
        step(&model, &mut data, &ground);
        worst_pen = worst_pen.max(-min_corner_gap(&data, half, &ground));
    }
    let rest = DVec3::from_slice(&data.qpos[..3]);
    let mut drift: f64 = 0.0;
    while data.time < 11.0 {
        step(&model, &mut data, &ground);
        worst_pen = worst_pen.max(-min_corner_gap(&data, half, &ground));
        drift = drift.max((DVec3::from_slice(&data.qpos[..3]) - rest).length());
    }
    eprintln!(
        "box: worst penetration {:.3} mm, drift over 10 s {:.4} mm",
        worst_pen * 1e3,
        drift * 1e3
    );
    assert!(worst_pen <= 0.002, "penetration {worst_pen}");
    assert!(drift <= 0.001, "drift {drift}");
    assert!(
        (data.qpos[2] - half.z).abs() < 0.002,
        "rest height {}",
        data.qpos[2]
    );
}

/// A block resting on an incline of `angle`; returns its displacement along the slope at
/// each `sample` time.
fn slide(angle: f64, mu: f64, samples: &[f64]) -> Vec<f64> {
    let half = DVec3::new(0.1, 0.1, 0.05);
    let model = free_box(1.0, half, Options::default());
    let ground = Plane::incline(angle);
    let mut data = Data::new(&model);
    data.friction = mu;
    // Bottom face on the plane: rotate the box like the plane and lift it by its half height.
    let rot = DQuat::from_rotation_y(angle);
    set_free_pose(&mut data.qpos, ground.normal * (half.z + 0.0005), rot);
    let start = DVec3::from_slice(&data.qpos[..3]);
    // Down the slope: rising towards -x, so down is +x along the surface.
    let down = DVec3::new(angle.cos(), 0.0, -angle.sin());
    let mut out = Vec::new();
    for &t in samples {
        while data.time < t - 1e-9 {
            step(&model, &mut data, &ground);
        }
        out.push((DVec3::from_slice(&data.qpos[..3]) - start).dot(down));
    }
    out
}

#[test]
fn static_friction_holds_below_the_friction_angle() {
    let mu: f64 = 0.5;
    let angle = 0.8 * mu.atan();
    let s = slide(angle, mu, &[0.5, 5.5]);
    let moved = (s[1] - s[0]).abs();
    eprintln!(
        "incline at 0.8 friction angle: moved {:.4} mm in 5 s",
        moved * 1e3
    );
    assert!(moved < 0.001, "block crept {moved} m");
}

#[test]
fn block_slides_with_coulomb_acceleration_above_the_friction_angle() {
    let mu: f64 = 0.5;
    let angle = 1.2 * mu.atan();
    let want = 9.81 * (angle.sin() - mu * angle.cos());
    // Displacement s = a t^2 / 2 + v0 t + s0: the second difference over equal spans gives a.
    let (t0, t1, t2) = (0.5, 1.0, 1.5);
    let s = slide(angle, mu, &[t0, t1, t2]);
    let h = t1 - t0;
    let a = (s[2] - 2.0 * s[1] + s[0]) / (h * h);
    eprintln!("incline at 1.2 friction angle: a = {a:.4} m/s^2, analytic {want:.4}");
    assert!((a - want).abs() / want < 0.05, "acceleration {a} vs {want}");
}

/// A four-wheeled cart whose wheels are velocity-controlled about their axles (y).
fn cart(kd: f64, radius: f64) -> Model {
    let half = DVec3::new(0.2, 0.1, 0.03);
    let chassis = RigidInertia::from_com(2.0, DVec3::ZERO, box_inertia(2.0, half));
    let mut bodies = vec![body(
        "chassis",
        WORLD,
        JointKind::Free,
        DVec3::ZERO,
        chassis,
    )];
    let mut geoms = vec![];
    for (k, (x, y)) in [(0.15, 0.13), (0.15, -0.13), (-0.15, 0.13), (-0.15, -0.13)]
        .into_iter()
        .enumerate()
    {
        let wheel = RigidInertia::from_com(0.2, DVec3::ZERO, cylinder_y_inertia(0.2, radius, 0.02));
        let mut b = body(
            &format!("wheel{k}"),
            0,
            JointKind::Revolute { axis: DVec3::Y },
            DVec3::new(x, y, 0.0),
            wheel,
        );
        b.dof = DofProps {
            effort: 5.0,
            ..DofProps::default()
        };
        bodies.push(b);
        geoms.push(Geom {
            body: k + 1,
            shape: Shape::Cylinder {
                radius,
                half_length: 0.01,
            },
            pos: DVec3::ZERO,
            rot: z_to_y(),
        });
    }
    let mut m = Model::new(bodies, geoms, Options::default());
    for d in 6..m.nv {
        m.dof_actuator[d] = Actuator::Velocity { kd };
    }
    m
}

#[test]
fn driven_wheels_roll_without_slip() {
    let r = 0.05;
    // Gain low enough that the commanded torque stays below the traction limit mu N r.
    let model = cart(0.05, r);
    let mut data = Data::new(&model);
    set_free_pose(
        &mut data.qpos,
        DVec3::new(0.0, 0.0, r + 0.001),
        DQuat::IDENTITY,
    );
    for d in 6..model.nv {
        data.ctrl[d] = 4.0;
    }
    let ground = Plane::flat();
    while data.time < 3.0 {
        step(&model, &mut data, &ground);
    }
    let v = (data.xrot[0] * DVec3::from_slice(&data.qvel[..3])).x;
    let w: f64 = data.qvel[6..].iter().sum::<f64>() / 4.0;
    eprintln!(
        "cart: v = {v:.5} m/s, w r = {:.5} m/s, wheel speed {w:.3} rad/s",
        w * r
    );
    assert!(w > 2.0, "wheels barely turn: {w}");
    assert!(
        (v - w * r).abs() / (w * r) < 0.02,
        "slip: v {v} vs w r {}",
        w * r
    );
}

#[test]
fn resting_contact_force_carries_the_weight() {
    let half = DVec3::new(0.1, 0.1, 0.05);
    let model = free_box(2.0, half, Options::default());
    let mut data = Data::new(&model);
    set_free_pose(&mut data.qpos, DVec3::new(0.0, 0.0, 0.051), DQuat::IDENTITY);
    let ground = Plane::flat();
    while data.time < 1.0 {
        step(&model, &mut data, &ground);
    }
    let f = data.body_contact_force[0];
    assert!(
        (f.z - 2.0 * 9.81).abs() < 1e-3 * 2.0 * 9.81,
        "support force {f:?}"
    );
    assert!(f.truncate().length() < 1e-6);
}

#[test]
fn sphere_rolls_down_an_incline_at_five_sevenths_g_sin() {
    let (r, m, angle) = (0.05, 0.5, 0.2f64);
    let model = ball(r, m);
    let ground = Plane::incline(angle);
    let mut data = Data::new(&model);
    set_free_pose(&mut data.qpos, ground.normal * r, DQuat::IDENTITY);
    let down = DVec3::new(angle.cos(), 0.0, -angle.sin());
    let mut s = [0.0; 3];
    for (k, t) in [0.5, 1.0, 1.5].into_iter().enumerate() {
        while data.time < t - 1e-9 {
            step(&model, &mut data, &ground);
        }
        s[k] = DVec3::from_slice(&data.qpos[..3]).dot(down);
    }
    let a = (s[2] - 2.0 * s[1] + s[0]) / 0.25;
    let want = 5.0 / 7.0 * 9.81 * angle.sin();
    eprintln!("rolling sphere: a = {a:.4}, analytic {want:.4}");
    assert!(
        (a - want).abs() / want < 0.05,
        "rolling acceleration {a} vs {want}"
    );
}

/// A geom on a body that no dof moves (a fixed base's root link) sunk into the ground makes
/// no contact: nothing could push it out, and its rows would have no Jacobian. The arm on
/// it still steps normally and lands on the ground.
#[test]
fn geoms_on_world_fixed_bodies_make_no_contact() {
    let inertia = RigidInertia::from_com(
        1.0,
        DVec3::ZERO,
        glam::DMat3::from_diagonal(DVec3::splat(0.01)),
    );
    let bodies = vec![
        BodySpec {
            name: "base".into(),
            parent: WORLD,
            joint: JointKind::Fixed,
            joint_name: "base".into(),
            pos: DVec3::new(0.0, 0.0, 0.02),
            rot: glam::DMat3::IDENTITY,
            inertia,
            dof: DofProps::default(),
        },
        BodySpec {
            name: "arm".into(),
            parent: 0,
            joint: JointKind::Revolute { axis: DVec3::Y },
            joint_name: "shoulder".into(),
            pos: DVec3::new(0.0, 0.0, 0.3),
            rot: glam::DMat3::IDENTITY,
            inertia: RigidInertia::from_com(
                1.0,
                DVec3::new(0.2, 0.0, 0.0),
                glam::DMat3::from_diagonal(DVec3::splat(0.01)),
            ),
            dof: DofProps::default(),
        },
    ];
    let geoms = vec![
        // The base's box reaches 3 cm below the ground.
        Geom {
            body: 0,
            shape: Shape::Box {
                half: DVec3::new(0.1, 0.1, 0.05),
            },
            pos: DVec3::ZERO,
            rot: glam::DMat3::IDENTITY,
        },
        Geom {
            body: 1,
            shape: Shape::Sphere { radius: 0.05 },
            pos: DVec3::new(0.4, 0.0, 0.0),
            rot: glam::DMat3::IDENTITY,
        },
    ];
    let model = Model::new(bodies, geoms, Options::default());
    let mut data = Data::new(&model);
    let ground = Plane::flat();
    let mut arm_landed = false;
    for _ in 0..400 {
        step(&model, &mut data, &ground);
        assert!(
            data.contacts.iter().all(|c| c.body != 0),
            "contact on the fixed base"
        );
        arm_landed |= data.contacts.iter().any(|c| c.body == 1);
        assert!(data.is_finite());
    }
    assert!(arm_landed, "the arm's sphere should reach the ground");
}

/// A disk lying nearly flat, tumbling through flat at 30 rad/s: its rising rim point is the
/// lowest now, the far side dips in within the step. The lowest rim point's place races round
/// the rim as it passes flat, and a contact taking that jump for its own path curvature once
/// pushed the rising side up and gained energy (236 J in one step of a Go2-W fall); an
/// impact must lose energy.
#[test]
fn a_disk_tumbling_through_flat_gains_no_energy() {
    use uprise_sim::kinematics::{fwd_position, fwd_velocity, kinetic_energy, potential_energy};
    let (r, half, m, tilt) = (0.1, 0.02, 1.0, 0.05f64);
    let b = body(
        "disk",
        WORLD,
        JointKind::Free,
        DVec3::ZERO,
        RigidInertia::from_com(m, DVec3::ZERO, cylinder_y_inertia(m, r, 2.0 * half)),
    );
    let geom = Geom {
        body: 0,
        shape: Shape::Cylinder {
            radius: r,
            half_length: half,
        },
        pos: DVec3::ZERO,
        rot: z_to_y(),
    };
    let model = Model::new(vec![b], vec![geom], Options::default());
    let ground = Plane::flat();
    let energy = |data: &mut Data| {
        fwd_position(&model, data);
        fwd_velocity(&model, data);
        kinetic_energy(&model, data) + potential_energy(&model, data)
    };
    for spin in [-30.0, 30.0] {
        let mut data = Data::new(&model);
        // The disk's axis (body y) tilted `tilt` from the vertical, its lowest point on the
        // ground.
        let z = half * tilt.cos() + r * tilt.sin();
        set_free_pose(
            &mut data.qpos,
            DVec3::new(0.0, 0.0, z),
            DQuat::from_rotation_x(std::f64::consts::FRAC_PI_2 + tilt),
        );
        data.qvel[3] = spin;
        let e0 = energy(&mut data);
        let mut gain: f64 = 0.0;
        for _ in 0..10 {
            step(&model, &mut data, &ground);
            gain = gain.max(energy(&mut data) - e0);
        }
        eprintln!("disk tumbling at {spin} rad/s: energy {e0:.3} J, largest gain {gain:.4} J");
        assert!(gain < 0.01 * e0, "gained {gain} J of {e0} J");
    }
}

/// A rod strikes the ground with one end while its other end, 2 mm up, comes down at
/// 0.3 m/s: the free step would not close that gap, so the solve first leaves its contacts
/// out; but the impact at the first end swings the second end down at over 1 m/s, so they
/// must join the solve. They do: the second end is stopped at the surface with an impulse,
/// and the step equals the one solved with every contact from the start (to 1e-9 m/s).
#[test]
fn a_speculative_contact_the_solve_would_close_joins_it() {
    let half = DVec3::new(0.25, 0.02, 0.02);
    let ground = Plane::flat();
    let run = |defer: bool| {
        // Solved to convergence, so that the two row sets' solutions can be compared (12
        // sweeps leave this impact 2e-4 m/s from either).
        let opt = Options {
            defer_speculative_contacts: defer,
            solver_iterations: 2000,
            solver_tolerance: 1e-12,
            ..Options::default()
        };
        let model = free_box(1.0, half, opt);
        let mut data = Data::new(&model);
        // Frictionless, so that the step is unique (four corners' friction is not) and the
        // two solves must agree.
        data.friction = 0.0;
        // The -x end 0.2 mm above the ground, the +x end 2 mm higher.
        let tilt = 0.002 / (2.0 * half.x);
        let rot = DQuat::from_rotation_y(-tilt);
        set_free_pose(&mut data.qpos, DVec3::new(0.0, 0.0, 0.5), rot);
        step_to_pose(&model, &mut data);
        let lift = 0.0002 - min_corner_gap(&data, half, &ground);
        set_free_pose(&mut data.qpos, DVec3::new(0.0, 0.0, 0.5 + lift), rot);
        // Down at 1 m/s, turning so that the -x end comes down at 1.7 m/s and the +x end at
        // 0.3 m/s (body-frame angular velocity about y).
        data.qvel[2] = -1.0;
        data.qvel[4] = -2.8;
        step(&model, &mut data, &ground);
        // The poses after the step (a step leaves those it started from).
        step_to_pose(&model, &mut data);
        data
    };
    let (deferred, all) = (run(true), run(false));
    let far_end = |d: &Data| {
        d.contacts
            .iter()
            .filter(|c| c.point.x > 0.2)
            .map(|c| c.impulse[0])
            .sum::<f64>()
    };
    let gap = min_corner_gap(&deferred, half, &ground);
    eprintln!(
        "far end's normal impulse {:.4} N s (all contacts from the start: {:.4}); lowest corner after the step {:.3} mm",
        far_end(&deferred),
        far_end(&all),
        gap * 1e3
    );
    assert!(far_end(&deferred) > 0.01, "the far end took no impulse");
    assert!(gap > -0.0005, "a corner went {:.2} mm deep", -gap * 1e3);
    for (a, b) in deferred.qvel.iter().zip(&all.qvel) {
        assert!(
            (a - b).abs() < 1e-9,
            "{:?} vs {:?}",
            deferred.qvel,
            all.qvel
        );
    }
}

/// Poses (`xpos`, `xrot`) from `qpos` without stepping.
fn step_to_pose(model: &Model, data: &mut Data) {
    uprise_sim::kinematics::fwd_position(model, data);
}
