//! Articulated-body algorithm: O(n) forward dynamics (RBDA table 7.1; floating base as in
//! RBDA section 9.3), gravity as a fictitious base acceleration.

use crate::data::Data;
use crate::model::{JointKind, Model, WORLD};
use crate::rnea::velocity_product;
use crate::spatial::{Force, Motion};

/// Forward dynamics: `(qpos, qvel, tau)` => `qacc = M^-1 (tau - C - g)`, armature included.
/// Needs [`crate::kinematics::fwd_position`] and [`crate::kinematics::fwd_velocity`] first.
pub fn aba(model: &Model, data: &mut Data, tau: &[f64]) {
    let nb = model.nbody();
    // Pass 1: rigid-body inertias and bias forces p = v x* I v.
    for b in 0..nb {
        let inertia = &data.body_inertia[b];
        let v = data.cvel[b];
        data.ia[b] = inertia.to_articulated();
        data.cfrc[b] = v.cross_force(&inertia.mul_motion(&v));
    }
    // Pass 2: articulated inertias from the leaves to the root.
    for b in (0..nb).rev() {
        let p = model.body_parent[b];
        let JointKind::Revolute { .. } = model.body_joint[b] else {
            continue;
        };
        let d = model.body_dofadr[b];
        let s = data.cdof[d];
        let u = data.ia[b].mul_motion(&s);
        let dd = s.dot(&u) + model.dof[d].armature;
        let dinv = 1.0 / dd;
        let uu = tau[d] - s.dot(&data.cfrc[b]);
        data.aba_u[d] = u;
        data.aba_dinv[d] = dinv;
        data.aba_uu[d] = uu;
        if p != WORLD {
            let c = velocity_product(model, data, b);
            let mut ia = data.ia[b];
            ia.sub_outer(&u, dinv);
            let pa = data.cfrc[b] + ia.mul_motion(&c) + u.scale(uu * dinv);
            let ia_parent = ia.to_parent(&data.x_parent[b]);
            data.ia[p] += ia_parent;
            let f = data.x_parent[b].inv_apply_force(&pa);
            data.cfrc[p] += f;
        }
    }
    // Pass 3: accelerations from the root to the leaves.
    let gravity = Motion::new(glam::DVec3::ZERO, -model.gravity());
    for b in 0..nb {
        let p = model.body_parent[b];
        let a_parent = if p == WORLD { gravity } else { data.cacc[p] };
        let a_in = data.x_parent[b].apply_motion(&a_parent);
        let da = model.body_dofadr[b];
        data.cacc[b] = match model.body_joint[b] {
            JointKind::Revolute { .. } => {
                let s = data.cdof[da];
                let a = a_in + velocity_product(model, data, b);
                let qdd = data.aba_dinv[da] * (data.aba_uu[da] - a.dot(&data.aba_u[da]));
                data.qacc[da] = qdd;
                a + s.scale(qdd)
            }
            JointKind::Free => {
                // a = (I^A)^-1 (f_tau - p^A) with S^T f_tau = tau; then S qdd = a - X a_p - c.
                // S maps (world translation, body rotation) rates to (w, R^T v).
                let rot = data.xrot[b];
                let f_tau = Force {
                    ang: glam::DVec3::new(tau[da + 3], tau[da + 4], tau[da + 5]),
                    lin: rot.transpose() * glam::DVec3::new(tau[da], tau[da + 1], tau[da + 2]),
                };
                let rhs = f_tau - data.cfrc[b];
                let mut m = data.ia[b].to_matrix();
                for k in 0..6 {
                    m[k][k] += model.dof[da + if k < 3 { 3 + k } else { k - 3 }].armature;
                }
                let x = solve6(
                    m,
                    [
                        rhs.ang.x, rhs.ang.y, rhs.ang.z, rhs.lin.x, rhs.lin.y, rhs.lin.z,
                    ],
                );
                let a = Motion::new(
                    glam::DVec3::new(x[0], x[1], x[2]),
                    glam::DVec3::new(x[3], x[4], x[5]),
                );
                let rel = a - a_in - velocity_product(model, data, b);
                data.qacc[da..da + 3].copy_from_slice(&(rot * rel.lin).to_array());
                data.qacc[da + 3..da + 6].copy_from_slice(&rel.ang.to_array());
                a
            }
            JointKind::Fixed => a_in,
        };
    }
}

/// Solves a symmetric positive-definite 6x6 system by Cholesky.
fn solve6(mut a: [[f64; 6]; 6], mut b: [f64; 6]) -> [f64; 6] {
    for j in 0..6 {
        let mut d = a[j][j];
        for k in 0..j {
            d -= a[j][k] * a[j][k];
        }
        let d = d.sqrt();
        a[j][j] = d;
        for i in j + 1..6 {
            let mut s = a[i][j];
            for k in 0..j {
                s -= a[i][k] * a[j][k];
            }
            a[i][j] = s / d;
        }
    }
    for i in 0..6 {
        let mut s = b[i];
        for k in 0..i {
            s -= a[i][k] * b[k];
        }
        b[i] = s / a[i][i];
    }
    for i in (0..6).rev() {
        let mut s = b[i];
        for k in i + 1..6 {
            s -= a[k][i] * b[k];
        }
        b[i] = s / a[i][i];
    }
    b
}
