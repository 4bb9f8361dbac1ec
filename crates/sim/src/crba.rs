//! Composite rigid-body algorithm (RBDA table 6.2) for the joint-space inertia, and its
//! sparse `L^T D L` factorisation and solves (RBDA tables 6.3, 6.4), which cost O(n d) for a
//! tree of depth d instead of O(n^3).

use crate::data::Data;
use crate::model::{Model, WORLD};
use crate::spatial::{Motion, Transform};

/// Joint-space inertia: `qpos` (after [`crate::kinematics::fwd_position`]) => `qm`, with
/// armature on the diagonal: the entries `(i, j)` with `j` on `i`'s path to the root, in
/// the sparse rows described at [`Data::qm`].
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
        let adr = model.dof_path_adr[i];
        for (m, &j) in model.dof_path(i).iter().enumerate() {
            data.qm[adr + m] = data.dof_motion_w[j].dot(&f);
        }
        data.qm[adr] += model.dof[i].armature;
    }
}

/// Factorises `qm + diag(qdamp)` into `qld` as `L^T D L` (D on the diagonal, unit-lower L
/// below it), in `qm`'s sparse rows.
///
/// Eliminating dof `k` updates each ancestor `i = path_k[m]` at the columns of `i`'s own
/// path, which is the tail `path_k[m..]` of `k`'s: row `i` takes a contiguous
/// `row_i -= a * row_k[m..]`.
pub fn factor(model: &Model, data: &mut Data) {
    let h = &mut data.qld;
    h.copy_from_slice(&data.qm);
    for k in 0..model.nv {
        h[model.dof_path_adr[k]] += data.qdamp[k];
    }
    for k in (0..model.nv).rev() {
        let path = model.dof_path(k);
        let (head, row_k) = h.split_at_mut(model.dof_path_adr[k]);
        let row_k = &mut row_k[..path.len()];
        for m in 1..path.len() {
            let i = path[m];
            let a = row_k[m] / row_k[0];
            let row_i = &mut head[model.dof_path_adr[i]..model.dof_path_adr[i + 1]];
            for (hi, hk) in row_i.iter_mut().zip(&row_k[m..]) {
                *hi -= a * hk;
            }
            row_k[m] = a;
        }
    }
}

/// Solves `(qm + diag(qdamp)) x = b` in place with the factor from [`factor`].
pub fn solve(model: &Model, qld: &[f64], x: &mut [f64]) {
    let nv = model.nv;
    // L^T y = b, from the leaves up.
    for i in (0..nv).rev() {
        let row = &qld[model.dof_path_adr[i]..model.dof_path_adr[i + 1]];
        let xi = x[i];
        for (l, &j) in row[1..].iter().zip(&model.dof_path(i)[1..]) {
            x[j] -= l * xi;
        }
        x[i] = xi / row[0];
    }
    // L x = y, from the root down.
    for i in 0..nv {
        let row = &qld[model.dof_path_adr[i]..model.dof_path_adr[i + 1]];
        let mut acc = x[i];
        for (l, &j) in row[1..].iter().zip(&model.dof_path(i)[1..]) {
            acc -= l * x[j];
        }
        x[i] = acc;
    }
}

/// `y = qm x` with `qm` in the sparse rows of [`crba`] (for tests and energy checks).
pub fn mul_m(model: &Model, qm: &[f64], x: &[f64], y: &mut [f64]) {
    y.iter_mut().for_each(|v| *v = 0.0);
    for i in 0..model.nv {
        let row = &qm[model.dof_path_adr[i]..model.dof_path_adr[i + 1]];
        y[i] += row[0] * x[i];
        for (m, &j) in row[1..].iter().zip(&model.dof_path(i)[1..]) {
            y[i] += m * x[j];
            y[j] += m * x[i];
        }
    }
}
