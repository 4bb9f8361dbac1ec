//! Small models built in code for the physics tests.
#![allow(dead_code)]

use glam::{DMat3, DVec3};
use uprise_sim::model::{BodySpec, DofProps, Geom, JointKind, Model, Options, Shape, WORLD};
use uprise_sim::spatial::RigidInertia;

pub fn body(
    name: &str,
    parent: usize,
    joint: JointKind,
    pos: DVec3,
    inertia: RigidInertia,
) -> BodySpec {
    BodySpec {
        name: name.into(),
        parent,
        joint,
        joint_name: name.into(),
        pos,
        rot: DMat3::IDENTITY,
        inertia,
        dof: DofProps::default(),
    }
}

pub fn box_inertia(mass: f64, half: DVec3) -> DMat3 {
    let s = half * 2.0;
    DMat3::from_diagonal(
        DVec3::new(
            s.y * s.y + s.z * s.z,
            s.x * s.x + s.z * s.z,
            s.x * s.x + s.y * s.y,
        ) * (mass / 12.0),
    )
}

/// A free box of `mass` and half extents `half`, with a box geom.
pub fn free_box(mass: f64, half: DVec3, opt: Options) -> Model {
    let b = body(
        "box",
        WORLD,
        JointKind::Free,
        DVec3::ZERO,
        RigidInertia::from_com(mass, DVec3::ZERO, box_inertia(mass, half)),
    );
    Model::new(
        vec![b],
        vec![Geom {
            body: 0,
            shape: Shape::Box { half },
            pos: DVec3::ZERO,
            rot: DMat3::IDENTITY,
        }],
        opt,
    )
}

/// Inertia of a solid cylinder about its centre, axis along y.
pub fn cylinder_y_inertia(mass: f64, r: f64, len: f64) -> DMat3 {
    let ia = 0.5 * mass * r * r;
    let it = mass * (3.0 * r * r + len * len) / 12.0;
    DMat3::from_diagonal(DVec3::new(it, ia, it))
}

/// Rotation taking a geom's z axis to the body's y axis (for wheels).
pub fn z_to_y() -> DMat3 {
    DMat3::from_rotation_x(-std::f64::consts::FRAC_PI_2)
}

/// A free solid sphere of radius `r` and mass `m` with a sphere geom.
pub fn ball(r: f64, m: f64) -> Model {
    let i = DMat3::from_diagonal(DVec3::splat(0.4 * m * r * r));
    let b = body(
        "ball",
        WORLD,
        JointKind::Free,
        DVec3::ZERO,
        RigidInertia::from_com(m, DVec3::ZERO, i),
    );
    let geom = Geom {
        body: 0,
        shape: Shape::Sphere { radius: r },
        pos: DVec3::ZERO,
        rot: DMat3::IDENTITY,
    };
    Model::new(vec![b], vec![geom], Options::default())
}
