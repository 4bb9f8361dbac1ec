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
        for d in da..da + nv {
            let s = model.dof_motion[d];
            // c = v x (S qd): zero for the free joint, whose S qd is v itself.
            a += v.cross_motion(&s.scale(data.qvel[d]));
            if let Some(qdd) = qacc {
                a += s.scale(qdd[d]);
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
            let mut tau = model.dof_motion[d].dot(&data.cfrc[b]);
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
