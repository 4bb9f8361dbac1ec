//! Forward kinematics: body poses from `qpos`, body velocities from `qvel`.

use glam::{DMat3, DQuat, DVec3};

use crate::data::Data;
use crate::model::{JointKind, Model, WORLD};
use crate::spatial::{Motion, Transform};
use crate::trig::{sin_cos_lanes, LANES};

/// `base * R(axis, angle)` from the angle's sine and cosine. About a coordinate axis (nearly
/// every URDF joint) it mixes two of `base`'s columns: 12 products instead of a Rodrigues
/// matrix and a 3x3 product.
#[inline(always)]
fn rotate_about(base: DMat3, axis: DVec3, s: f64, c: f64) -> DMat3 {
    let (b0, b1, b2) = (base.x_axis, base.y_axis, base.z_axis);
    // Columns (u, v) turn as u' = c u + s v, v' = c v - s u.
    let turn = |u: DVec3, v: DVec3| (u * c + v * s, v * c - u * s);
    if axis == DVec3::X {
        let (u, v) = turn(b1, b2);
        DMat3::from_cols(b0, u, v)
    } else if axis == DVec3::Y {
        let (u, v) = turn(b2, b0);
        DMat3::from_cols(v, b1, u)
    } else if axis == DVec3::Z {
        let (u, v) = turn(b0, b1);
        DMat3::from_cols(u, v, b2)
    } else {
        // Rodrigues: c I + s [a]x + (1 - c) a a^T.
        let a = axis;
        let t = a * (1.0 - c);
        base * DMat3::from_cols(
            DVec3::new(c + t.x * a.x, t.x * a.y + s * a.z, t.x * a.z - s * a.y),
            DVec3::new(t.y * a.x - s * a.z, c + t.y * a.y, t.y * a.z + s * a.x),
            DVec3::new(t.z * a.x + s * a.y, t.z * a.y - s * a.x, c + t.z * a.z),
        )
    }
}

/// `sin(q + d), cos(q + d)` from `sin q, cos q` by angle addition, with a series for the
/// small step `d` (truncated below 1e-18 for |d| <= 0.2 rad, 40 rad/s at 5 ms; the rest
/// is a few ulp of rounding): half the cost of a fresh `sin_cos` of a general angle.
#[inline]
fn sin_cos_ahead((s, c): (f64, f64), d: f64) -> (f64, f64) {
    let (sd, cd) = if d.abs() <= 0.2 {
        let d2 = d * d;
        let sd = d
            * (1.0
                - d2 / 6.0
                    * (1.0
                        - d2 / 20.0 * (1.0 - d2 / 42.0 * (1.0 - d2 / 72.0 * (1.0 - d2 / 110.0)))));
        let cd = 1.0
            - d2 / 2.0
                * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0 * (1.0 - d2 / 56.0 * (1.0 - d2 / 90.0))));
        (sd, cd)
    } else {
        d.sin_cos()
    };
    (s * cd + c * sd, c * cd - s * sd)
}

/// Revolute body `b`'s pose relative to its parent, its joint angle given by sine and cosine.
// Always inlined, as are `joint_pose` and `place`: a pose handed through memory was read
// back before its stores had landed (a stalled load was a third of `place`'s samples).
#[inline(always)]
fn revolute_pose(model: &Model, b: usize, axis: DVec3, (s, c): (f64, f64)) -> (DMat3, DVec3) {
    (
        rotate_about(model.body_rot[b], axis, s, c),
        model.body_pos[b],
    )
}

/// A body's pose relative to its parent at joint coordinates `q` (the body's slice of
/// `qpos`).
#[inline(always)]
fn joint_pose(model: &Model, b: usize, q: &[f64]) -> (DMat3, DVec3) {
    match model.body_joint[b] {
        JointKind::Free => {
            let quat = DQuat::from_xyzw(q[4], q[5], q[6], q[3]);
            // Renormalise here too: a user may write an unnormalised quaternion.
            let quat = quat.normalize();
            (DMat3::from_quat(quat), DVec3::new(q[0], q[1], q[2]))
        }
        JointKind::Revolute { axis } => revolute_pose(model, b, axis, q[0].sin_cos()),
        JointKind::Fixed => (model.body_rot[b], model.body_pos[b]),
    }
}

/// World pose of body `b` from its parent's (already placed) and its pose relative to it.
#[inline(always)]
fn place(
    xrot: &mut [DMat3],
    xpos: &mut [DVec3],
    b: usize,
    parent: usize,
    rot_rel: DMat3,
    pos_rel: DVec3,
) {
    if parent == WORLD {
        xrot[b] = rot_rel;
        xpos[b] = pos_rel;
    } else {
        xrot[b] = xrot[parent] * rot_rel;
        xpos[b] = xpos[parent] + xrot[parent] * pos_rel;
    }
}

/// `joint_sincos` of every revolute joint's angle, [`LANES`] joints at a time.
fn joint_sin_cos(model: &Model, data: &mut Data) {
    let nbody = model.nbody();
    let mut angle = [0.0; LANES];
    let mut body = [0; LANES];
    let mut n = 0;
    for b in 0..=nbody {
        if b < nbody && matches!(model.body_joint[b], JointKind::Revolute { .. }) {
            angle[n] = data.qpos[model.body_qposadr[b]];
            body[n] = b;
            n += 1;
        }
        // Unused lanes keep an earlier chunk's (finite) angles.
        if n == LANES || (b == nbody && n > 0) {
            let (s, c) = sin_cos_lanes(&angle);
            for i in 0..n {
                data.joint_sincos[body[i]] = (s[i], c[i]);
            }
            n = 0;
        }
    }
}

/// Position stage: `qpos` => `x_parent`, `xrot`, `xpos`, `dof_axis`, `dof_lin`.
pub fn fwd_position(model: &Model, data: &mut Data) {
    joint_sin_cos(model, data);
    for b in 0..model.nbody() {
        let qa = model.body_qposadr[b];
        let (rot_rel, pos_rel) = match model.body_joint[b] {
            JointKind::Revolute { axis } => revolute_pose(model, b, axis, data.joint_sincos[b]),
            _ => joint_pose(model, b, &data.qpos[qa..]),
        };
        data.x_parent[b] = Transform::from_pose(rot_rel, pos_rel);
        place(
            &mut data.xrot,
            &mut data.xpos,
            b,
            model.body_parent[b],
            rot_rel,
            pos_rel,
        );
        let dofs = model.body_dofadr[b]..model.body_dofadr[b] + model.body_joint[b].nv();
        for d in dofs {
            let s = if model.body_joint[b] == JointKind::Free && d - model.body_dofadr[b] < 3 {
                // World axis e_k seen from the body: R^T e_k (free-joint translations).
                Motion::new(DVec3::ZERO, rot_rel.row(d - model.body_dofadr[b]))
            } else {
                model.dof_motion[d]
            };
            data.cdof[d] = s;
            data.dof_axis[d] = data.xrot[b] * s.ang;
            data.dof_lin[d] = data.xrot[b] * s.lin;
        }
    }
}

/// Predicted poses: where the semi-implicit step would put every body at the predicted
/// velocity (`qvel_free` unless a second contact pass set it), `qpos (+) dt qvel_pred` =>
/// `xrot_next`, `xpos_next`. Collision compares them with
/// the linear prediction `dt J v` to see the curvature of fast-swinging links. Runs after
/// [`fwd_position`] of the same step, whose joint sines and cosines it steps on.
pub fn predict_poses(model: &Model, data: &mut Data) {
    let dt = model.opt.dt;
    for b in 0..model.nbody() {
        let qa = model.body_qposadr[b];
        let da = model.body_dofadr[b];
        let v = &data.qvel_pred[da..];
        let (rot_rel, pos_rel) = match model.body_joint[b] {
            JointKind::Free => {
                let q = &data.qpos[qa..qa + 7];
                let quat = DQuat::from_xyzw(q[4], q[5], q[6], q[3]).normalize();
                let w = DVec3::new(v[3], v[4], v[5]);
                (
                    DMat3::from_quat(quat * crate::integrate::rotation_step(w, dt)),
                    DVec3::new(q[0] + dt * v[0], q[1] + dt * v[1], q[2] + dt * v[2]),
                )
            }
            JointKind::Revolute { axis } => {
                let sin_cos = sin_cos_ahead(data.joint_sincos[b], dt * v[0]);
                revolute_pose(model, b, axis, sin_cos)
            }
            JointKind::Fixed => joint_pose(model, b, &[]),
        };
        let p = model.body_parent[b];
        place(
            &mut data.xrot_next,
            &mut data.xpos_next,
            b,
            p,
            rot_rel,
            pos_rel,
        );
    }
}

/// Velocity stage: `qvel` (after [`fwd_position`]) => `cvel`, body frame.
pub fn fwd_velocity(model: &Model, data: &mut Data) {
    for b in 0..model.nbody() {
        let p = model.body_parent[b];
        let mut v = if p == WORLD {
            Motion::ZERO
        } else {
            data.x_parent[b].apply_motion(&data.cvel[p])
        };
        let da = model.body_dofadr[b];
        for d in da..da + model.body_joint[b].nv() {
            v += data.cdof[d].scale(data.qvel[d]);
        }
        data.cvel[b] = v;
    }
}

/// World-frame velocity of a point `p` (world coordinates) fixed to body `b`.
pub fn point_velocity(data: &Data, b: usize, p: DVec3) -> DVec3 {
    let v = data.cvel[b];
    let w = data.xrot[b] * v.ang;
    data.xrot[b] * v.lin + w.cross(p - data.xpos[b])
}

/// Centre of mass of the whole model in the world, after [`fwd_position`].
pub fn center_of_mass(model: &Model, data: &Data) -> DVec3 {
    let mut sum = DVec3::ZERO;
    let mut mass = 0.0;
    for b in 0..model.nbody() {
        let i = &data.body_inertia[b];
        sum += (data.xpos[b] + data.xrot[b] * i.com()) * i.mass;
        mass += i.mass;
    }
    sum / mass
}

/// Linear and angular momentum (about the world origin) in the world frame, after
/// [`fwd_position`] and [`fwd_velocity`].
pub fn momentum(model: &Model, data: &Data) -> (DVec3, DVec3) {
    let mut lin = DVec3::ZERO;
    let mut ang = DVec3::ZERO;
    for b in 0..model.nbody() {
        let h = data.body_inertia[b].mul_motion(&data.cvel[b]);
        // Body-frame momentum at the body origin to the world frame at the world origin.
        let l = data.xrot[b] * h.lin;
        let a = data.xrot[b] * h.ang + data.xpos[b].cross(l);
        lin += l;
        ang += a;
    }
    (lin, ang)
}

/// Kinetic energy, after [`fwd_position`] and [`fwd_velocity`] (armature excluded).
pub fn kinetic_energy(model: &Model, data: &Data) -> f64 {
    (0..model.nbody())
        .map(|b| 0.5 * data.cvel[b].dot(&data.body_inertia[b].mul_motion(&data.cvel[b])))
        .sum()
}

/// Gravitational potential energy, after [`fwd_position`].
pub fn potential_energy(model: &Model, data: &Data) -> f64 {
    let g = model.gravity();
    (0..model.nbody())
        .map(|b| {
            let i = &data.body_inertia[b];
            -i.mass * g.dot(data.xpos[b] + data.xrot[b] * i.com())
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sine_and_cosine_a_step_ahead_match_libm() {
        for q in [-3.0, -1.2, 0.0, 0.4, 2.9, 40.0] {
            for d in [-0.5, -0.2, -0.013, 0.0, 1e-9, 0.05, 0.199, 0.2, 0.21] {
                let (s, c) = sin_cos_ahead(f64::sin_cos(q), d);
                let (ws, wc) = f64::sin_cos(q + d);
                // The reference itself rounds `q + d` (half an ulp of it).
                let tol = 4e-16 + (q + d).abs() * 1.2e-16;
                assert!((s - ws).abs() < tol && (c - wc).abs() < tol, "q {q} d {d}");
            }
        }
    }

    #[test]
    fn rotation_about_an_axis_matches_glam() {
        let base = DMat3::from_quat(DQuat::from_xyzw(0.3, -0.5, 0.2, 0.8).normalize());
        let general = DVec3::new(0.3, -0.4, 0.5).normalize();
        for axis in [DVec3::X, DVec3::Y, DVec3::Z, general, -DVec3::Y] {
            for q in [-2.7, -0.3, 0.0, 0.9, 3.1] {
                let (s, c) = f64::sin_cos(q);
                let got = rotate_about(base, axis, s, c);
                let want = base * DMat3::from_axis_angle(axis, q);
                let err = (got - want)
                    .to_cols_array()
                    .iter()
                    .fold(0.0f64, |m, e| m.max(e.abs()));
                assert!(err < 1e-14, "axis {axis} q {q}: {err}");
            }
        }
    }
}
