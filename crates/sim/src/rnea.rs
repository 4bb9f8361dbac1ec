//! Recursive Newton-Euler algorithm: inverse dynamics (RBDA table 5.1), with gravity as a
//! fictitious base acceleration.

use glam::DVec3;

use crate::data::Data;
use crate::model::{JointKind, Model, WORLD};
use crate::spatial::Motion;

/// Inverse dynamics: `(qpos, qvel, qacc)` => `qfrc_inverse = M(q) qacc + C(q, v) + g(q)`,
/// armature included. Needs [`crate::kinematics::fwd_position`] first.
pub fn rnea(model: &Model, data: &mut Data, qacc: &[f64]) {
    crate::crba::common_frame(model, data);
    rnea_core(model, data, Some(qacc));
    data.qfrc_inverse.copy_from_slice(&data.scratch);
}

/// Bias forces: `qfrc_bias = C(q, v) + g(q)`, i.e. [`rnea`] at zero acceleration.
pub fn bias(model: &Model, data: &mut Data) {
    crate::crba::common_frame(model, data);
    bias_after_common_frame(model, data);
}

/// [`bias`] with [`crate::crba::common_frame`] already run this step.
pub(crate) fn bias_after_common_frame(model: &Model, data: &mut Data) {
    rnea_core(model, data, None);
    data.qfrc_bias.copy_from_slice(&data.scratch);
}

/// The joint's velocity-product acceleration `c = S' qd + v x (S qd)` of body `b`, body
/// frame (for the ABA). Revolute: `v x (S qd)`. Free (world-frame translation):
/// `(0, -w x v_lin)`, since `S` turns with the body while `v x (S qd) = v x v = 0`.
pub fn velocity_product(model: &Model, data: &Data, b: usize) -> Motion {
    let v = data.cvel[b];
    match model.body_joint[b] {
        JointKind::Revolute { .. } => {
            let d = model.body_dofadr[b];
            v.cross_motion(&data.cdof[d].scale(data.qvel[d]))
        }
        JointKind::Free => Motion::new(DVec3::ZERO, -v.ang.cross(v.lin)),
        JointKind::Fixed => Motion::ZERO,
    }
}

/// Shared passes, in the common frame (world axes about the root's origin, a fixed point of
/// space for this step): velocities and accelerations add down the tree and forces up it
/// with no transforms. A dof's motion `S` turns with its body, so `S' = v x S`; a free
/// joint's translations are world axes (`S' = 0`). The result lands in `data.scratch`.
fn rnea_core(model: &Model, data: &mut Data, qacc: Option<&[f64]>) {
    let gravity = Motion::new(DVec3::ZERO, -model.gravity());
    // Forward pass: velocities, accelerations and the net force each body needs.
    for b in 0..model.nbody() {
        let p = model.body_parent[b];
        let (mut v, mut a) = if p == WORLD {
            (Motion::ZERO, gravity)
        } else {
            (data.cvel_w[p], data.cacc[p])
        };
        let da = model.body_dofadr[b];
        let nvb = model.body_joint[b].nv();
        let mut vj = Motion::ZERO;
        for d in da..da + nvb {
            vj += data.dof_motion_w[d].scale(data.qvel[d]);
        }
        v += vj;
        // The moving part of the joint's motion: all of a revolute's, a free joint's turns.
        let turning = match model.body_joint[b] {
            JointKind::Free => {
                let mut t = Motion::ZERO;
                for d in da + 3..da + 6 {
                    t += data.dof_motion_w[d].scale(data.qvel[d]);
                }
                t
            }
            _ => vj,
        };
        a += v.cross_motion(&turning);
        if let Some(qdd) = qacc {
            for d in da..da + nvb {
                a += data.dof_motion_w[d].scale(qdd[d]);
            }
        }
        data.cvel_w[b] = v;
        data.cacc[b] = a;
        let inertia = &data.cinert[b];
        data.cfrc[b] = inertia.mul_motion(&a) + v.cross_force(&inertia.mul_motion(&v));
    }
    // Backward pass: project onto joint axes and pass the rest to the parent.
    for b in (0..model.nbody()).rev() {
        let da = model.body_dofadr[b];
        for d in da..da + model.body_joint[b].nv() {
            let mut tau = data.dof_motion_w[d].dot(&data.cfrc[b]);
            if let Some(qdd) = qacc {
                tau += model.dof[d].armature * qdd[d];
            }
            data.scratch[d] = tau;
        }
        let p = model.body_parent[b];
        if p != WORLD {
            let f = data.cfrc[b];
            data.cfrc[p] += f;
        }
    }
}
