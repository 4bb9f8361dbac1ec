//! Recursive Newton-Euler algorithm: inverse dynamics (RBDA table 5.1), with gravity as a
//! fictitious base acceleration.

use crate::data::Data;
use crate::model::{Model, WORLD};
use crate::spatial::Motion;

/// Inverse dynamics: `(qpos, qvel, qacc)` => `qfrc_inverse = M(q) qacc + C(q, v) + g(q)`,
/// armature included. Needs [`crate::kinematics::fwd_position`] and
/// [`crate::kinematics::fwd_velocity`] first.
pub fn rnea(model: &Model, data: &mut Data, qacc: &[f64]) {
    rnea_core(model, data, Some(qacc));
    data.qfrc_inverse.copy_from_slice(&data.scratch);
}

/// Bias forces: `qfrc_bias = C(q, v) + g(q)`, i.e. [`rnea`] at zero acceleration.
pub fn bias(model: &Model, data: &mut Data) {
    rnea_core(model, data, None);
    data.qfrc_bias.copy_from_slice(&data.scratch);
}

/// The joint's velocity-product acceleration `c = S' qd + v x (S qd)` of body `b`, body
/// frame. Revolute: `v x (S qd)`. Free (world-frame translation): `(0, -w x v_lin)`, since
/// `S` turns with the body while `v x (S qd) = v x v = 0`.
pub fn velocity_product(model: &Model, data: &Data, b: usize) -> Motion {
    let v = data.cvel[b];
    match model.body_joint[b] {
        crate::model::JointKind::Revolute { .. } => {
            let d = model.body_dofadr[b];
            v.cross_motion(&data.cdof[d].scale(data.qvel[d]))
        }
        crate::model::JointKind::Free => Motion::new(glam::DVec3::ZERO, -v.ang.cross(v.lin)),
        crate::model::JointKind::Fixed => Motion::ZERO,
    }
}

/// Shared passes; the result lands in `data.scratch`.
fn rnea_core(model: &Model, data: &mut Data, qacc: Option<&[f64]>) {
    let gravity = Motion::new(glam::DVec3::ZERO, -model.gravity());
    // Forward pass: accelerations and the net force each body needs.
    for b in 0..model.nbody() {
        let p = model.body_parent[b];
        let a_parent = if p == WORLD { gravity } else { data.cacc[p] };
        let mut a = data.x_parent[b].apply_motion(&a_parent);
        let da = model.body_dofadr[b];
        let nv = model.body_joint[b].nv();
        let v = data.cvel[b];
        a += velocity_product(model, data, b);
        for d in da..da + nv {
            if let Some(qdd) = qacc {
                a += data.cdof[d].scale(qdd[d]);
            }
        }
        data.cacc[b] = a;
        let inertia = &data.body_inertia[b];
        data.cfrc[b] = inertia.mul_motion(&a) + v.cross_force(&inertia.mul_motion(&v));
    }
    // Backward pass: project onto joint axes and pass the rest to the parent.
    for b in (0..model.nbody()).rev() {
        let da = model.body_dofadr[b];
        for d in da..da + model.body_joint[b].nv() {
            let mut tau = data.cdof[d].dot(&data.cfrc[b]);
            if let Some(qdd) = qacc {
                tau += model.dof[d].armature * qdd[d];
            }
            data.scratch[d] = tau;
        }
        let p = model.body_parent[b];
        if p != WORLD {
            let f = data.x_parent[b].inv_apply_force(&data.cfrc[b]);
            data.cfrc[p] += f;
        }
    }
}
