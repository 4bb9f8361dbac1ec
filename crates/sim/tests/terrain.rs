//! Bodies on generated terrains: resting across a stair edge, rolling down a slope.

mod scenes;

use glam::{DQuat, DVec3};
use scenes::*;
use uprise_sim::model::{set_free_pose, Options};
use uprise_sim::{step, Data, Ground, Terrain, TerrainConfig, TerrainKind};

/// A free box of `half` extents placed level on the stairs' second tread (x from -3.4 to
/// -3.1, 0.28 m high) with its centre at `(x, y)`: after 1 s it must rest on the tread,
/// level, and move under 1 mm in the next 5 s.
fn rests_level_on_the_tread(what: &str, mass: f64, half: DVec3, x: f64, y: f64) {
    let cfg = TerrainConfig::default();
    let terrain = Terrain::generate(&[TerrainKind::Stairs], 0.5, 1, 1, 0, &cfg);
    let (z_top, _) = terrain.height_normal(-3.3, y);
    let (z_low, _) = terrain.height_normal(-3.55, y);
    assert!(z_top - z_low > 0.1, "no step there: {z_low} .. {z_top}");
    let model = free_box(mass, half, Options::default());
    let mut data = Data::new(&model);
    set_free_pose(
        &mut data.qpos,
        DVec3::new(x, y, z_top + half.z + 0.001),
        DQuat::IDENTITY,
    );
    while data.time < 1.0 {
        step(&model, &mut data, &terrain);
    }
    let rest = DVec3::from_slice(&data.qpos[..3]);
    while data.time < 6.0 {
        step(&model, &mut data, &terrain);
    }
    let moved = (DVec3::from_slice(&data.qpos[..3]) - rest).length();
    let tilt = (data.xrot[0].z_axis.z).acos();
    eprintln!(
        "{what} on the stair edge: rests at z {:.4} (step top {z_top:.3}), tilt {tilt:.4} rad, moved {:.3} mm in 5 s",
        rest.z,
        moved * 1e3
    );
    assert!(
        (rest.z - (z_top + half.z)).abs() < 0.003,
        "{what} not on the step: {}",
        rest.z
    );
    assert!(tilt < 0.01, "{what} tipped by {tilt} rad");
    assert!(moved < 0.001, "{what} moved {moved} m");
}

#[test]
fn box_resting_across_a_stair_edge_stays_put() {
    // A 0.3 m box whose centre is 5 cm inside the tread's outer edge (x = -3.4) rests on the
    // tread and on that edge, overhanging the lower step by 0.1 m.
    rests_level_on_the_tread("box", 2.0, DVec3::new(0.15, 0.1, 0.05), -3.35, 0.0);
}

#[test]
fn sphere_rolls_down_a_generated_slope_at_the_analytic_rate() {
    let cfg = TerrainConfig::default();
    let terrain = Terrain::generate(&[TerrainKind::Slopes], 0.5, 1, 1, 0, &cfg);
    let slope = 0.2 + 0.4 * 0.5;
    let angle = f64::atan(slope);
    let (r, m) = (0.05, 0.5);
    let model = ball(r, m);
    let mut data = Data::new(&model);
    // On the face rising towards +x from the tile's -x edge: start high on it, roll towards -x.
    let (x0, y0) = (-2.0, 0.0);
    let (z, n) = terrain.height_normal(x0, y0);
    assert!(
        (n.z - angle.cos()).abs() < 1e-6,
        "not on a face of the slope: n {n:?}"
    );
    set_free_pose(
        &mut data.qpos,
        DVec3::new(x0, y0, z) + n * r,
        DQuat::IDENTITY,
    );
    let down = DVec3::new(-angle.cos(), 0.0, -angle.sin());
    let mut s = [0.0; 3];
    for (k, t) in [0.1, 0.3, 0.5].into_iter().enumerate() {
        while data.time < t - 1e-9 {
            step(&model, &mut data, &terrain);
        }
        s[k] = DVec3::from_slice(&data.qpos[..3]).dot(down);
    }
    let a = (s[2] - 2.0 * s[1] + s[0]) / (0.2 * 0.2);
    let want = 5.0 / 7.0 * 9.81 * angle.sin();
    eprintln!(
        "sphere on a {:.0}% slope: a = {a:.4} m/s^2, analytic {want:.4}",
        slope * 100.0
    );
    assert!(
        (a - want).abs() / want < 0.05,
        "rolling acceleration {a} vs {want}"
    );
}

#[test]
fn wheel_rolled_into_a_stair_riser_stays_out_of_it() {
    let cfg = TerrainConfig::default();
    let terrain = Terrain::generate(&[TerrainKind::Stairs], 0.5, 1, 1, 0, &cfg);
    // The step at x = -3.4 rises 0.14 m over its riser cell x in [-3.5, -3.4]; a wheel on
    // the lower tread rolls into it at 1 m/s, axis along y. Its rim meets the riser's steep
    // face, which is under neither its centre nor its lowest point (before the narrow phase
    // looked for each face's deepest point, it rolled 38 mm into the riser); it then rolls
    // back and over the lower step's edge (1.8 mm into that riser without ridge contacts).
    let (z_low, n_low) = terrain.height_normal(-3.6, 0.0);
    let (_, n_riser) = terrain.height_normal(-3.45, 0.0);
    assert!(n_low.z > 0.999 && n_riser.z < 0.7, "no riser: {n_riser:?}");
    let (r, len, m) = (0.08, 0.04, 0.5);
    let b = body(
        "wheel",
        uprise_sim::model::WORLD,
        uprise_sim::model::JointKind::Free,
        DVec3::ZERO,
        uprise_sim::spatial::RigidInertia::from_com(m, DVec3::ZERO, cylinder_y_inertia(m, r, len)),
    );
    let shape = uprise_sim::model::Shape::Cylinder {
        radius: r,
        half_length: 0.5 * len,
    };
    let geom = uprise_sim::model::Geom {
        body: 0,
        shape,
        pos: DVec3::ZERO,
        rot: z_to_y(),
    };
    let model = uprise_sim::model::Model::new(vec![b], vec![geom], Options::default());
    let mut data = Data::new(&model);
    set_free_pose(
        &mut data.qpos,
        DVec3::new(-3.65, 0.0, z_low + r),
        DQuat::IDENTITY,
    );
    data.qvel[0] = 1.0;
    data.qvel[4] = 1.0 / r;
    // The deepest of the wheel's tread and rim samples below the surface (its distance to the
    // nearest surface point).
    let mut worst: f64 = 0.0;
    let mut reached: f64 = f64::NEG_INFINITY;
    while data.time < 1.0 {
        step(&model, &mut data, &terrain);
        let (rot, c) = (data.xrot[0] * z_to_y(), data.xpos[0]);
        reached = reached.max(c.x);
        for k in 0..72 {
            let ang = k as f64 * std::f64::consts::TAU / 72.0;
            for u in [-0.5, -0.25, 0.0, 0.25, 0.5] {
                let p = c + rot * DVec3::new(r * ang.cos(), r * ang.sin(), u * len);
                if let Some((d, _)) = terrain.depth(p) {
                    worst = worst.max(-d);
                }
            }
        }
    }
    eprintln!(
        "wheel into a riser: front of the wheel reached x {:.4} (riser foot -3.5), worst depth {:.2} mm",
        reached + r,
        worst * 1e3
    );
    assert!(worst < 0.001, "wheel {worst} m deep in the riser");
}

#[test]
fn thin_bar_resting_on_a_stair_edge_between_its_vertices_stays_level() {
    // A thigh-sized bar across the tread's outer edge (x = -3.4, samples every 0.1 m along
    // y), centred at y = 0.05 so that no edge vertex is under it: its tread-side corners and
    // the edge's ridge between the vertices carry it, its centre 2 cm in from the edge
    // (without ridge contacts it tips 0.45 rad and its centre sinks 45 mm).
    rests_level_on_the_tread("bar", 0.5, DVec3::new(0.1, 0.0125, 0.017), -3.38, 0.05);
}

#[test]
fn exit_along_a_direction_matches_the_geometry() {
    use uprise_sim::collision::exit_along;
    use uprise_sim::model::Shape;
    let cases = [
        (
            Shape::Box {
                half: DVec3::new(1.0, 2.0, 3.0),
            },
            DVec3::new(0.5, 0.0, 0.0),
            DVec3::X,
            1.5,
        ),
        (
            Shape::Sphere { radius: 1.0 },
            DVec3::new(0.0, 0.0, 0.5),
            DVec3::Z,
            1.5,
        ),
        (
            Shape::Cylinder {
                radius: 1.0,
                half_length: 0.5,
            },
            DVec3::ZERO,
            DVec3::X,
            1.0,
        ),
        (
            Shape::Cylinder {
                radius: 1.0,
                half_length: 0.5,
            },
            DVec3::ZERO,
            DVec3::new(1.0, 0.0, 1.0).normalize(),
            0.5 * std::f64::consts::SQRT_2,
        ),
        (
            Shape::Capsule {
                radius: 0.5,
                half_length: 1.0,
            },
            DVec3::new(0.0, 0.0, 0.9),
            -DVec3::Z,
            0.6,
        ),
        (
            Shape::Capsule {
                radius: 0.5,
                half_length: 1.0,
            },
            DVec3::ZERO,
            DVec3::X,
            0.5,
        ),
    ];
    for (shape, q, dir, want) in cases {
        let t = exit_along(&shape, q, dir).unwrap();
        assert!(
            (t - want).abs() < 1e-12,
            "{shape:?} from {q} along {dir}: {t}, want {want}"
        );
    }
}

#[test]
fn thin_bar_pierced_by_a_stair_edge_is_pushed_out_upwards() {
    let cfg = TerrainConfig::default();
    let terrain = Terrain::generate(&[TerrainKind::Stairs], 0.5, 1, 1, 0, &cfg);
    // A thigh-sized bar along the tread's outer edge (x = -3.4), its centre 10 mm below the
    // edge: the edge is inside it, nearer its top face than its bottom one. Pushed away from
    // its nearest face, it was driven down into the step (and its state went non-finite
    // within the second); it must come out.
    let (z_top, _) = terrain.height_normal(-3.3, 0.05);
    let half = DVec3::new(0.1, 0.0125, 0.017);
    let model = free_box(0.5, half, Options::default());
    let mut data = Data::new(&model);
    set_free_pose(
        &mut data.qpos,
        DVec3::new(-3.4, 0.05, z_top - 0.010),
        DQuat::from_rotation_z(std::f64::consts::FRAC_PI_2),
    );
    while data.time < 1.0 {
        step(&model, &mut data, &terrain);
    }
    let mut deepest: f64 = 0.0;
    for i in 0..5 {
        for j in 0..5 {
            for k in 0..5 {
                let s = DVec3::new(i as f64, j as f64, k as f64) / 2.0 - DVec3::ONE;
                let p = data.xpos[0] + data.xrot[0] * (s * half);
                if let Some((d, _)) = terrain.depth(p) {
                    deepest = deepest.max(-d);
                }
            }
        }
    }
    eprintln!(
        "bar pierced by a stair edge: after 1 s centre z {:.4} (step top {z_top:.3}), deepest point {:.2} mm",
        data.xpos[0].z,
        deepest * 1e3
    );
    assert!(data.is_finite(), "non-finite state");
    assert!(deepest < 0.002, "bar still {deepest} m deep");
}

/// Ground far below, with one convex vertex at the origin (a peak, as on rough ground).
struct OnePeak;

impl Ground for OnePeak {
    fn height_normal(&self, _x: f64, _y: f64) -> (f64, DVec3) {
        (-10.0, DVec3::Z)
    }
    fn for_each_vertex_near(&self, x: f64, y: f64, radius: f64, f: &mut dyn FnMut(usize, DVec3)) {
        if x.hypot(y) <= radius {
            f(0, DVec3::ZERO);
        }
    }
}

/// A 0.2 m cube of 1 kg at rest with its centre at `centre`, its poses and velocities computed.
fn box_at_rest(centre: DVec3) -> (uprise_sim::Model, Data) {
    let model = free_box(1.0, DVec3::splat(0.1), Options::default());
    let mut data = Data::new(&model);
    set_free_pose(&mut data.qpos, centre, DQuat::IDENTITY);
    uprise_sim::kinematics::fwd_position(&model, &mut data);
    uprise_sim::kinematics::fwd_velocity(&model, &mut data);
    (model, data)
}

#[test]
fn a_ground_vertex_deep_in_a_box_is_pushed_along_the_face_it_entered() {
    // The peak is 12 mm into the box's bottom face (its nearest), 20 mm from a side face.
    // The unconstrained step carries the box 15 mm sideways and 6 mm down: the peak is then
    // 18 mm deep through the bottom face but only 5 mm from the side face, its nearest. The
    // contact must read the step as 6 mm deeper through the bottom, not as 7 mm of the gap
    // opening (which once let a thigh sink 18 mm onto a stair's corner).
    let (model, mut data) = box_at_rest(DVec3::new(-0.08, 0.0, 0.088));
    let dt = model.opt.dt;
    data.qvel_pred.iter_mut().for_each(|v| *v = 0.0);
    data.qvel_pred[0] = -0.015 / dt;
    data.qvel_pred[2] = -0.006 / dt;
    uprise_sim::kinematics::predict_poses(&model, &mut data);
    uprise_sim::collision::collide(&model, &mut data, &OnePeak);
    assert_eq!(data.contacts.len(), 1, "{:?}", data.contacts);
    let c = data.contacts[0];
    assert!((c.gap + 0.012).abs() < 1e-9, "gap {}", c.gap);
    assert!(c.normal.abs_diff_eq(DVec3::Z, 1e-9), "normal {}", c.normal);
    let advance = c.advance.unwrap();
    assert!((advance + 0.006).abs() < 1e-9, "advance {advance}");
}

#[test]
fn a_second_collision_pass_adds_what_the_constrained_step_moves_into() {
    // A box 5 mm above a peak, at rest: the free step (gravity alone) does not reach the
    // peak within the look-ahead, so the first pass makes no contact. Had the first solve
    // sent the box down at 2 m/s (an impact elsewhere on a robot swings a link so), the
    // step along that velocity goes 5 mm into the peak: the second pass must add that
    // contact, marked as predicted along the first solve's velocity.
    let (model, mut data) = box_at_rest(DVec3::new(0.0, 0.0, 0.105));
    let dt = model.opt.dt;
    data.qvel_pred.iter_mut().for_each(|v| *v = 0.0);
    data.qvel_pred[2] = -9.81 * dt;
    uprise_sim::kinematics::predict_poses(&model, &mut data);
    uprise_sim::collision::collide(&model, &mut data, &OnePeak);
    assert!(data.contacts.is_empty(), "{:?}", data.contacts);

    // The first solve's velocity: the second pass looks again at the box only once that
    // velocity moves it by the contact margin or more against the free step.
    uprise_sim::crba::common_frame(&model, &mut data);
    data.qvel_free.copy_from_slice(&data.qvel_pred);
    data.qvel.copy_from_slice(&data.qvel_pred);
    data.qvel[2] -= 0.9 * model.opt.contact_margin / dt;
    assert!(!uprise_sim::collision::mark_moved_geoms(&model, &mut data));
    data.qvel[2] = -2.0;
    assert!(uprise_sim::collision::mark_moved_geoms(&model, &mut data));
    data.qvel_pred.copy_from_slice(&data.qvel);
    uprise_sim::kinematics::predict_poses(&model, &mut data);
    let added = uprise_sim::collision::collide_again(&model, &mut data, &OnePeak);
    assert_eq!(added, 1);
    assert_eq!(data.contacts.len(), 1, "{:?}", data.contacts);
    let c = data.contacts[0];
    assert!(c.second_pass);
    assert!((c.gap - 0.005).abs() < 1e-9, "gap {}", c.gap);
    let advance = c.advance.unwrap();
    assert!((advance + 2.0 * dt).abs() < 1e-9, "advance {advance}");

    // A contact of the first pass stays as it was, even where the second prediction moves
    // away from it: the first solve's impulse may be what holds it there.
    data.qvel_pred[2] = 1.0;
    uprise_sim::kinematics::predict_poses(&model, &mut data);
    let added = uprise_sim::collision::collide_again(&model, &mut data, &OnePeak);
    assert_eq!(added, 0);
    assert_eq!(data.contacts, vec![c]);
}

/// Flat ground at z = 0 for x >= 0; for x < 0 a plane through the y axis of slope `down`
/// (m/m) going down away from it (a stair's nose, a convex edge) or, for negative `down`,
/// rising (a tread meeting the next stair's face, a concave fold).
struct Crease {
    down: f64,
}

impl Crease {
    fn face(&self) -> DVec3 {
        DVec3::new(-self.down, 0.0, 1.0).normalize()
    }
}

impl Ground for Crease {
    fn height_normal(&self, x: f64, _y: f64) -> (f64, DVec3) {
        if x >= 0.0 {
            (0.0, DVec3::Z)
        } else {
            (self.down * x, self.face())
        }
    }
    fn for_each_normal_near(&self, x: f64, _y: f64, radius: f64, f: &mut dyn FnMut(DVec3)) {
        if x + radius >= 0.0 {
            f(DVec3::Z);
        }
        if x - radius < 0.0 {
            f(self.face());
        }
    }
    fn max_height_near(&self, x: f64, _y: f64, half_side: f64) -> f64 {
        (-self.down * (x - half_side).min(0.0)).max(0.0)
    }
}

/// A free wheel (axis along y) of radius `r` and half-width `half` with its centre at
/// `centre`, moving down at `vz`, its poses, velocities and free-step poses computed.
fn wheel_at(r: f64, half: f64, centre: DVec3, vz: f64) -> (uprise_sim::Model, Data) {
    let m = 0.5;
    let b = body(
        "wheel",
        uprise_sim::model::WORLD,
        uprise_sim::model::JointKind::Free,
        DVec3::ZERO,
        uprise_sim::spatial::RigidInertia::from_com(
            m,
            DVec3::ZERO,
            cylinder_y_inertia(m, r, 2.0 * half),
        ),
    );
    let geom = uprise_sim::model::Geom {
        body: 0,
        shape: uprise_sim::model::Shape::Cylinder {
            radius: r,
            half_length: half,
        },
        pos: DVec3::ZERO,
        rot: z_to_y(),
    };
    let model = uprise_sim::model::Model::new(vec![b], vec![geom], Options::default());
    let mut data = Data::new(&model);
    set_free_pose(&mut data.qpos, centre, DQuat::IDENTITY);
    data.qvel[2] = vz;
    free_step_poses(&model, &mut data);
    (model, data)
}

/// Poses and velocities of the state, and the poses after a step at its velocity.
fn free_step_poses(model: &uprise_sim::Model, data: &mut Data) {
    uprise_sim::kinematics::fwd_position(model, data);
    uprise_sim::kinematics::fwd_velocity(model, data);
    data.qvel_pred.copy_from_slice(&data.qvel);
    uprise_sim::kinematics::predict_poses(model, data);
}

#[test]
fn a_wheel_straddling_a_stair_nose_meets_the_tread_at_the_edge() {
    // The rim point deepest along the nose's sloped face lies 0.4 mm beyond the edge, over
    // the tread, 0.5 mm above it; the point deepest along the tread's normal lies over the
    // sloped face. Each is over the other's face, and neither used to make a contact, so a
    // wheel falling at 4 m/s met the nose only once past the edge (a KYON ankle went 11 mm
    // into the sloped face so). The point over the tread makes the contact.
    let nose = Crease { down: 1.4 };
    let r = 0.05;
    let m = nose.face();
    let centre = DVec3::new(0.0004, 0.0, 0.0005) + m * r;
    let (model, mut data) = wheel_at(r, 0.02, centre, -4.0);
    uprise_sim::collision::collide(&model, &mut data, &nose);
    let at_edge = data
        .contacts
        .iter()
        .find(|c| (c.gap - 0.0005).abs() < 1e-9)
        .unwrap_or_else(|| panic!("no contact at the edge: {:?}", data.contacts));
    // A push on a rim point goes through the axis (it never spins the wheel).
    assert!(
        at_edge.normal.abs_diff_eq(m, 1e-9),
        "normal {}",
        at_edge.normal
    );
}

/// Ground far below, with one ridge along y (a stair's edge) at height `z`.
struct OneRidge {
    z: f64,
}

impl Ground for OneRidge {
    fn height_normal(&self, _x: f64, _y: f64) -> (f64, DVec3) {
        (-10.0, DVec3::Z)
    }
    fn for_each_edge_near(
        &self,
        x: f64,
        _y: f64,
        half_side: f64,
        f: &mut dyn FnMut(usize, DVec3, DVec3),
    ) {
        if x.abs() <= half_side {
            f(
                0,
                DVec3::new(0.0, -0.1, self.z),
                DVec3::new(0.0, 0.1, self.z),
            );
        }
    }
}

#[test]
fn a_ridge_through_a_wheel_from_cap_to_cap_pushes_it_out_through_the_tread() {
    // The ridge runs along the axle 12 mm inside a wheel 20 mm wide: the caps are its
    // nearest surface (10 mm), but a push along the axle leaves the ridge inside the wheel,
    // and its sign flips as the ridge's deepest point crosses the wheel's mid-plane (a Go2-W
    // wheel sank 10.9 mm on a stair's edge so). The way out is up through the tread.
    let r = 0.05;
    let (model, mut data) = wheel_at(r, 0.01, DVec3::new(0.0, 0.0, r - 0.012), 0.0);
    uprise_sim::collision::collide(&model, &mut data, &OneRidge { z: 0.0 });
    assert_eq!(data.contacts.len(), 1, "{:?}", data.contacts);
    let c = data.contacts[0];
    assert!(c.normal.abs_diff_eq(DVec3::Z, 1e-9), "normal {}", c.normal);
    assert!((c.gap + 0.012).abs() < 1e-6, "gap {}", c.gap);
}

#[test]
fn a_corner_sliding_into_a_fold_meets_the_face_ahead_too() {
    // A 2 cm cube 9 mm above a tread, its near corners 5 mm short of where the next stair's
    // face rises (the fold), moving 18 mm towards it and 8.5 mm down within the step: the
    // tread's plane alone reads that as 0.5 mm of gap left, but the corners end 10 mm deep
    // in the rising face (a Go2-W thigh went 14.6 mm in so). They meet both faces.
    let fold = Crease { down: -1.4 };
    let half = DVec3::splat(0.01);
    let model = free_box(0.1, half, Options::default());
    let mut data = Data::new(&model);
    set_free_pose(
        &mut data.qpos,
        DVec3::new(0.015, 0.0, 0.019),
        DQuat::IDENTITY,
    );
    data.qvel[0] = -0.018 / model.opt.dt;
    data.qvel[2] = -0.0085 / model.opt.dt;
    free_step_poses(&model, &mut data);
    uprise_sim::collision::collide(&model, &mut data, &fold);
    // (The top corners, 29 mm above the tread, meet the rising face's plane first and make
    // their contacts with it alone, as before.)
    let m = fold.face();
    let on_face: Vec<_> = data
        .contacts
        .iter()
        .filter(|c| c.normal.abs_diff_eq(m, 1e-9) && c.point.z < 0.015)
        .collect();
    assert_eq!(on_face.len(), 2, "{:?}", data.contacts);
    for c in on_face {
        let after = c.gap + c.advance.unwrap();
        assert!((after + 0.0102).abs() < 5e-4, "gap after the step {after}");
    }
    let on_tread = data
        .contacts
        .iter()
        .filter(|c| c.normal == DVec3::Z)
        .count();
    assert_eq!(on_tread, 4, "{:?}", data.contacts);
}
