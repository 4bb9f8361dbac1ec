//! Composite rigid-body algorithm (RBDA table 6.2) for the joint-space inertia, and its
//! sparse `L^T D L` factorisation and solves (RBDA tables 6.3, 6.4), which cost O(n d) for a
//! tree of depth d instead of O(n^3).

use glam::DVec3;

use crate::data::Data;
use crate::model::{Model, FREE_DOFS, WORLD};
use crate::spatial::Motion;

/// Common-frame stage (MuJoCo's `mj_comPos`), after [`crate::kinematics::fwd_position`]:
/// each body's inertia (`cinert`) and each dof's motion (`dof_motion_w`) in world axes
/// about the root body's origin, shared by [`crba`] and the RNEA
/// ([`crate::rnea::bias`]). The origin moves with the robot, so magnitudes stay small
/// wherever it is; within a step it is a fixed point of space.
pub fn common_frame(model: &Model, data: &mut Data) {
    let origin = data.xpos[0];
    for b in 0..model.nbody() {
        data.cinert[b] = data.body_inertia[b].in_frame_at(&data.xrot[b], &data.xpos[b], &origin);
    }
    // A floating base's dofs, at the origin: translations along the world axes (0-2),
    // turns about its own axes (3-5).
    let nfree = if model.floating() { FREE_DOFS } else { 0 };
    if nfree > 0 {
        for k in 0..3 {
            data.dof_motion_w[k] = Motion::new(DVec3::ZERO, DVec3::AXES[k]);
            data.dof_motion_w[k + 3] = Motion::new(data.xrot[0].col(k), DVec3::ZERO);
        }
    }
    // Every other dof: its world axis, and the velocity it gives the point at the origin.
    for d in nfree..model.nv {
        let arm = origin - data.xpos[model.dof_body[d]];
        let ang = data.dof_axis[d];
        data.dof_motion_w[d] = Motion::new(ang, data.dof_lin[d] + ang.cross(arm));
    }
}

/// Joint-space inertia: `qpos` (after [`crate::kinematics::fwd_position`]) => `qm`, with
/// armature on the diagonal: the entries `(i, j)` with `j` on `i`'s path to the root, in
/// the sparse rows described at [`Data::qm`].
///
/// As MuJoCo's `mj_crb`, everything is expressed in one frame ([`common_frame`]):
/// composite inertias then add without transforms, and `M_ij = S_j . (I^c_i S_i)` is a
/// 6-vector dot product per pair.
pub fn crba(model: &Model, data: &mut Data) {
    common_frame(model, data);
    composite(model, data);
}

/// [`crba`] after [`common_frame`].
pub(crate) fn composite(model: &Model, data: &mut Data) {
    data.crb.copy_from_slice(&data.cinert);
    for b in (0..model.nbody()).rev() {
        let p = model.body_parent[b];
        if p != WORLD {
            let ic = data.crb[b];
            data.crb[p] += ic;
        }
    }
    // Every path of a floating tree ends in the base's six dofs, where `S_j . f` is a
    // component of `f.lin` or of `R^T f.ang`.
    let base_rt = data.xrot[0].transpose();
    for i in 0..model.nv {
        let f = data.crb[model.dof_body[i]].mul_motion(&data.dof_motion_w[i]);
        let path = model.dof_path(i);
        let own = model.dof_path_branch[i];
        let row = &mut data.qm[model.dof_path_adr[i]..model.dof_path_adr[i + 1]];
        for (q, &j) in row[..own].iter_mut().zip(&path[..own]) {
            *q = data.dof_motion_w[j].dot(&f);
        }
        if own < path.len() {
            let rt = base_rt * f.ang;
            let base = [rt.z, rt.y, rt.x, f.lin.z, f.lin.y, f.lin.x];
            row[own..own + FREE_DOFS].copy_from_slice(&base);
        }
        row[0] += model.dof[i].armature;
    }
}

/// Calls `f(j, l_ij)` for the off-diagonal entries of row `i` of `qld` (or `qm`), in path
/// order. A floating tree's rows end in the same six base dofs; that tail runs unrolled.
#[inline(always)]
pub(crate) fn for_each_ancestor(model: &Model, h: &[f64], i: usize, mut f: impl FnMut(usize, f64)) {
    let adr = model.dof_path_adr[i];
    let own = model.dof_path_branch[i];
    let row = &h[adr..model.dof_path_adr[i + 1]];
    for (l, &j) in row[1..own].iter().zip(&model.dof_path(i)[1..own]) {
        f(j, *l);
    }
    if own < row.len() {
        let base: &[f64; FREE_DOFS] = row[own..own + FREE_DOFS].try_into().unwrap();
        for (t, l) in base.iter().enumerate() {
            f(FREE_DOFS - 1 - t, *l);
        }
    }
}

/// Factorises `qm + diag(qdamp)` into `qld` as `L^T D L` (D on the diagonal, unit-lower L
/// below it), in `qm`'s sparse rows.
///
/// Eliminating dof `k` updates each ancestor `i = path_k[m]` at the columns of `i`'s own
/// path, which is the tail `path_k[m..]` of `k`'s: row `i` takes a contiguous
/// `row_i -= a * row_k[m..]`. In a floating tree each such update ends in the same six
/// base columns, and the base's rows are a packed 6x6 triangle at the start: those parts
/// run as fixed-size code (the order of operations, and so the result, is the same).
pub fn factor(model: &Model, data: &mut Data) {
    let h = &mut data.qld;
    h.copy_from_slice(&data.qm);
    for k in 0..model.nv {
        h[model.dof_path_adr[k]] += data.qdamp[k];
    }
    for k in (0..model.nv).rev() {
        let path = model.dof_path(k);
        let own = model.dof_path_branch[k];
        let (head, row_k) = h.split_at_mut(model.dof_path_adr[k]);
        let row_k = &mut row_k[..path.len()];
        let d = row_k[0];
        if own == path.len() {
            for m in 1..path.len() {
                let i = path[m];
                let a = row_k[m] / d;
                let row_i = &mut head[model.dof_path_adr[i]..model.dof_path_adr[i + 1]];
                for (hi, hk) in row_i.iter_mut().zip(&row_k[m..]) {
                    *hi -= a * hk;
                }
                row_k[m] = a;
            }
            continue;
        }
        let kb: [f64; FREE_DOFS] = row_k[own..own + FREE_DOFS].try_into().unwrap();
        // The ancestors on k's branch: their branch entries, then their six base entries.
        for m in 1..own {
            let i = path[m];
            let a = row_k[m] / d;
            let row_i = &mut head[model.dof_path_adr[i]..model.dof_path_adr[i + 1]];
            let (ri_own, ri_base) = row_i.split_at_mut(own - m);
            for (hi, hk) in ri_own.iter_mut().zip(&row_k[m..own]) {
                *hi -= a * hk;
            }
            let ri_base: &mut [f64; FREE_DOFS] = ri_base.try_into().unwrap();
            for (hi, hk) in ri_base.iter_mut().zip(&kb) {
                *hi -= a * hk;
            }
            row_k[m] = a;
        }
        // The base's rows: dof j's row (length j + 1) starts at j (j + 1) / 2.
        let base: &mut [f64; 21] = (&mut head[..21]).try_into().unwrap();
        for s in 0..FREE_DOFS {
            let a = kb[s] / d;
            let j = FREE_DOFS - 1 - s;
            let off = j * (j + 1) / 2;
            for t in 0..FREE_DOFS - s {
                base[off + t] -= a * kb[s + t];
            }
            row_k[own + s] = a;
        }
    }
}

/// Solves `(qm + diag(qdamp)) x = b` in place with the factor from [`factor`].
pub fn solve(model: &Model, qld: &[f64], x: &mut [f64]) {
    let nv = model.nv;
    // L^T y = b, from the leaves up.
    for i in (0..nv).rev() {
        let xi = x[i];
        for_each_ancestor(model, qld, i, |j, l| x[j] -= l * xi);
        x[i] = xi / qld[model.dof_path_adr[i]];
    }
    solve_down(model, qld, x);
}

/// The root-down half of [`solve`]: `x <- L^-1 x`.
pub(crate) fn solve_down(model: &Model, qld: &[f64], x: &mut [f64]) {
    for i in 0..model.nv {
        let mut acc = x[i];
        for_each_ancestor(model, qld, i, |j, l| acc -= l * x[j]);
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
