//! Composite rigid-body algorithm (RBDA table 6.2) for the joint-space inertia, and its
//! sparse `L^T D L` factorisation and solves (RBDA tables 6.3, 6.4), which cost O(n d) for a
//! tree of depth d instead of O(n^3).

use crate::data::Data;
use crate::model::{Model, WORLD};
use crate::spatial::{Motion, Transform};

const NONE: usize = usize::MAX;

/// Joint-space inertia: `qpos` (after [`crate::kinematics::fwd_position`]) => `qm`, with
/// armature on the diagonal. Only entries `(i, j)` where `j` is `i` or an ancestor of `i`
/// (and their mirrors) are written; the rest of `qm` is left as is.
///
/// As MuJoCo's `mj_crb`, everything is expressed in one frame (world axes, origin at the
/// root body, so magnitudes stay small wherever the robot is): composite inertias then add
/// without transforms, and `M_ij = S_j . (I^c_i S_i)` is a 6-vector dot product per pair.
pub fn crba(model: &Model, data: &mut Data) {
    let nv = model.nv;
    let origin = data.xpos[0];
    for b in 0..model.nbody() {
        let x = Transform::from_pose(data.xrot[b], data.xpos[b] - origin);
        data.crb[b] = data.body_inertia[b].to_parent(&x);
    }
    for b in (0..model.nbody()).rev() {
        let p = model.body_parent[b];
        if p != WORLD {
            let ic = data.crb[b];
            data.crb[p] += ic;
        }
    }
    // Each dof's motion in the common frame: its world axis, and the velocity it gives the
    // point at the origin.
    for d in 0..nv {
        let arm = origin - data.xpos[model.dof_body[d]];
        let ang = data.dof_axis[d];
        data.dof_motion_w[d] = Motion::new(ang, data.dof_lin[d] + ang.cross(arm));
    }
    for i in 0..nv {
        let f = data.crb[model.dof_body[i]].mul_motion(&data.dof_motion_w[i]);
        let mut j = i;
        while j != NONE {
            let mij = data.dof_motion_w[j].dot(&f);
            data.qm[i * nv + j] = mij;
            data.qm[j * nv + i] = mij;
            j = model.dof_parent[j];
        }
        data.qm[i * nv + i] += model.dof[i].armature;
    }
}

/// Factorises `qm + diag(qdamp)` into `qld` as `L^T D L` (D on the diagonal, unit-lower L
/// below it), exploiting the tree sparsity.
pub fn factor(model: &Model, data: &mut Data) {
    let nv = model.nv;
    let h = &mut data.qld;
    // Copy only the sparse pattern (rows k, ancestor columns).
    for k in 0..nv {
        let mut i = k;
        while i != NONE {
            h[k * nv + i] = data.qm[k * nv + i];
            i = model.dof_parent[i];
        }
        h[k * nv + k] += data.qdamp[k];
    }
    for k in (0..nv).rev() {
        let hkk = h[k * nv + k];
        let mut i = model.dof_parent[k];
        while i != NONE {
            let a = h[k * nv + i] / hkk;
            let mut j = i;
            while j != NONE {
                h[i * nv + j] -= a * h[k * nv + j];
                j = model.dof_parent[j];
            }
            h[k * nv + i] = a;
            i = model.dof_parent[i];
        }
    }
}

/// Solves `(qm + diag(qdamp)) x = b` in place with the factor from [`factor`].
pub fn solve(model: &Model, qld: &[f64], x: &mut [f64]) {
    let nv = model.nv;
    // L^T y = b, from the leaves up.
    for i in (0..nv).rev() {
        let xi = x[i];
        let mut j = model.dof_parent[i];
        while j != NONE {
            x[j] -= qld[i * nv + j] * xi;
            j = model.dof_parent[j];
        }
    }
    for i in 0..nv {
        x[i] /= qld[i * nv + i];
    }
    // L x = y, from the root down.
    for i in 0..nv {
        let mut acc = x[i];
        let mut j = model.dof_parent[i];
        while j != NONE {
            acc -= qld[i * nv + j] * x[j];
            j = model.dof_parent[j];
        }
        x[i] = acc;
    }
}

/// `y = qm x` using the sparse pattern of [`crba`] (for tests and energy checks).
pub fn mul_m(model: &Model, qm: &[f64], x: &[f64], y: &mut [f64]) {
    let nv = model.nv;
    y.iter_mut().for_each(|v| *v = 0.0);
    for i in 0..nv {
        y[i] += qm[i * nv + i] * x[i];
        let mut j = model.dof_parent[i];
        while j != NONE {
            y[i] += qm[i * nv + j] * x[j];
            y[j] += qm[i * nv + j] * x[i];
            j = model.dof_parent[j];
        }
    }
}
