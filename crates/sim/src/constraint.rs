//! Constraint stage: contacts with Coulomb friction, joint limits and joint friction loss,
//! solved for impulses at the velocity level by projected Gauss-Seidel (PGS).
//!
//! Each constraint row `r` has a Jacobian `J_r` and asks for a next velocity `J_r v'` that
//! meets a target (contacts: no approach beyond the gap, push-out of deep penetration;
//! friction: no slip; limits: no crossing), with the impulse in a set (normal `>= 0`,
//! friction inside the cone disk `|l_t| <= mu l_n`, friction loss in a box). With
//! `W_r = M^-1 J_r^T` from the sparse factorisation, a sweep updates each row in turn and
//! keeps `v' = v_free + sum_r W_r l_r` current (see docs/physics.md for the equations).

use glam::DVec3;

use crate::crba;
use crate::data::Data;
use crate::model::Model;

const NONE: usize = usize::MAX;

/// Dot product with four partial sums (a fixed order, so results are reproducible; a single
/// running sum would serialise on the add latency).
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// `(a . v, b . v, c . v)` in one pass over `v`, each with [`dot`]'s summation order.
#[inline]
fn dot3(a: &[f64], b: &[f64], c: &[f64], v: &[f64]) -> [f64; 3] {
    let n = v.len();
    let (a, b, c) = (&a[..n], &b[..n], &c[..n]);
    let mut acc = [[0.0f64; 4]; 3];
    let split = n - n % 4;
    for i in (0..split).step_by(4) {
        let x: &[f64; 4] = v[i..i + 4].try_into().unwrap();
        for (acc, row) in acc.iter_mut().zip([a, b, c]) {
            let r: &[f64; 4] = row[i..i + 4].try_into().unwrap();
            for k in 0..4 {
                acc[k] += r[k] * x[k];
            }
        }
    }
    let mut out = [0.0; 3];
    for ((o, acc), row) in out.iter_mut().zip(acc).zip([a, b, c]) {
        let tail: f64 = (split..n).map(|i| row[i] * v[i]).sum();
        *o = (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail;
    }
    out
}

/// `y += da a + db b + dc c` in one pass.
#[inline]
fn axpy3(y: &mut [f64], d: [f64; 3], a: &[f64], b: &[f64], c: &[f64]) {
    let n = y.len();
    let (a, b, c) = (&a[..n], &b[..n], &c[..n]);
    for i in 0..n {
        y[i] += d[0] * a[i] + d[1] * b[i] + d[2] * c[i];
    }
}

#[inline]
fn axpy(y: &mut [f64], a: f64, x: &[f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

/// Fills row `r` of `efc_j` with the Jacobian of the velocity of world point `p` on `body`
/// along `dir`, over the dofs on the body's path to the root.
fn point_row(model: &Model, data: &mut Data, r: usize, body: usize, p: DVec3, dir: DVec3) {
    let nv = model.nv;
    let row = &mut data.efc_j[r * nv..(r + 1) * nv];
    row.iter_mut().for_each(|x| *x = 0.0);
    let mut d = model.body_lastdof[body];
    while d != NONE {
        let arm = p - data.xpos[model.dof_body[d]];
        row[d] = data.dof_axis[d].dot(arm.cross(dir)) + data.dof_lin[d].dot(dir);
        d = model.dof_parent[d];
    }
}

/// Fills row `r` with `sign * e_d`; `slot` says which of the dof's impulses it is (0 lower
/// limit, 1 upper limit, 2 friction loss).
fn dof_row(model: &Model, data: &mut Data, r: usize, d: usize, sign: f64, slot: usize) {
    let nv = model.nv;
    let row = &mut data.efc_j[r * nv..(r + 1) * nv];
    row.iter_mut().for_each(|x| *x = 0.0);
    row[d] = sign;
    data.efc_dof[r] = (d, sign);
    data.efc_slot[r] = slot as u8;
}

/// Velocity target that closes a gap `gap` (>= 0) within the step, or pushes out a
/// penetration beyond `slop` by the fraction `erp` per step.
#[inline]
fn gap_target(gap: f64, dt: f64, erp: f64, slop: f64) -> f64 {
    if gap >= 0.0 {
        -gap / dt
    } else {
        erp * (-gap - slop).max(0.0) / dt
    }
}

/// Adds a limit row for `side` (0 lower, 1 upper) of dof `d` at row `r`.
fn add_limit_row(
    model: &Model,
    data: &mut Data,
    r: usize,
    d: usize,
    side: usize,
    gap: f64,
    sign: f64,
) {
    dof_row(model, data, r, d, sign, side);
    data.efc_target[r] = gap_target(gap, model.opt.dt, model.opt.contact_erp, 0.0);
    data.efc_lo[r] = 0.0;
    data.efc_hi[r] = f64::INFINITY;
    data.limit_rows[d] |= 1 << side;
}

/// `W_r = M^-1 J_r^T` and the regularised diagonal `J_r W_r` for rows `from..to`, all
/// right-hand sides solved together (dof-major scratch, then transposed into `efc_w`).
fn prepare_rows(model: &Model, data: &mut Data, from: usize, to: usize) {
    let nv = model.nv;
    let n = to - from;
    let stride = n;
    let x = &mut data.efc_scratch[..nv * stride];
    for r in 0..n {
        for d in 0..nv {
            x[d * stride + r] = data.efc_j[(from + r) * nv + d];
        }
    }
    crba::solve_many(model, &data.qld, x, n, stride);
    let reg = 1.0 + model.opt.regularization;
    for r in 0..n {
        let row = from + r;
        for d in 0..nv {
            data.efc_w[row * nv + d] = x[d * stride + r];
        }
        let (j, w) = (
            &data.efc_j[row * nv..(row + 1) * nv],
            &data.efc_w[row * nv..(row + 1) * nv],
        );
        data.efc_diag[row] = dot(j, w) * reg + 1e-14;
        data.efc_inv_diag[row] = 1.0 / data.efc_diag[row];
    }
}

/// Projected Gauss-Seidel sweeps over `nrow` rows (the first `3 ncon` are contacts), keeping
/// `qvel = qvel_free + W lambda` current. Returns the sweeps used and the last residual: the
/// largest velocity change (m/s or rad/s) any row's update made in the last sweep.
fn sweeps(
    model: &Model,
    data: &mut Data,
    ncon: usize,
    nrow: usize,
    max_sweeps: usize,
) -> (usize, f64) {
    let nv = model.nv;
    let Data {
        efc_j,
        efc_w,
        efc_diag,
        efc_lambda,
        efc_target,
        efc_lo,
        efc_hi,
        efc_t12,
        efc_fric,
        efc_inv_diag,
        efc_dof,
        qvel,
        contacts,
        ..
    } = data;
    let mut iters = 0;
    let mut residual = 0.0;
    for _ in 0..max_sweeps.max(1) {
        iters += 1;
        residual = 0.0f64;
        for ci in 0..ncon {
            let r = 3 * ci;
            let (jn, j1, j2) = (
                &efc_j[r * nv..(r + 1) * nv],
                &efc_j[(r + 1) * nv..(r + 2) * nv],
                &efc_j[(r + 2) * nv..(r + 3) * nv],
            );
            let [vn, v1, v2] = dot3(jn, j1, j2, qvel);
            // Normal: l_n <- max(0, l_n - (J_n v - target) / A_nn).
            let ln_old = efc_lambda[r];
            let ln = (ln_old - (vn - efc_target[r]) * efc_inv_diag[r]).max(0.0);
            let dn = ln - ln_old;
            residual = residual.max(dn.abs() * efc_diag[r]);
            // The friction rows see the normal update through the block's couplings (the
            // same velocities a fresh product would give, without a pass over v).
            let [step, a1n, a2n] = efc_fric[ci];
            let (v1, v2) = (v1 + a1n * dn, v2 + a2n * dn);
            // Friction: a step against the slip velocity, then projection onto the disk. The
            // step is isotropic (1 / largest eigenvalue of the 2x2 block) so that a sliding
            // contact's fixed point has its friction exactly opposite to its slip, as Coulomb's
            // law says; the block's own metric would skew it.
            let bound = contacts[ci].friction * ln;
            let (o1, o2) = (efc_lambda[r + 1], efc_lambda[r + 2]);
            let (mut l1, mut l2) = (o1 - v1 * step, o2 - v2 * step);
            let norm = (l1 * l1 + l2 * l2).sqrt();
            if norm > bound {
                let s = if norm > 0.0 { bound / norm } else { 0.0 };
                l1 *= s;
                l2 *= s;
            }
            let (d1, d2) = (l1 - o1, l2 - o2);
            if dn != 0.0 || d1 != 0.0 || d2 != 0.0 {
                axpy3(
                    qvel,
                    [dn, d1, d2],
                    &efc_w[r * nv..(r + 1) * nv],
                    &efc_w[(r + 1) * nv..(r + 2) * nv],
                    &efc_w[(r + 2) * nv..(r + 3) * nv],
                );
            }
            efc_lambda[r] = ln;
            efc_lambda[r + 1] = l1;
            efc_lambda[r + 2] = l2;
            residual = residual.max((d1.abs() + d2.abs()) * efc_t12[ci]);
        }
        for r in 3 * ncon..nrow {
            // Joint rows: J = sign * e_d, so J v needs one entry.
            let (d, sign) = efc_dof[r];
            let v = sign * qvel[d];
            let old = efc_lambda[r];
            let l = (old - (v - efc_target[r]) * efc_inv_diag[r]).clamp(efc_lo[r], efc_hi[r]);
            let dl = l - old;
            if dl != 0.0 {
                axpy(qvel, dl, &efc_w[r * nv..(r + 1) * nv]);
                efc_lambda[r] = l;
                residual = residual.max(dl.abs() * efc_diag[r]);
            }
        }
        if residual < model.opt.solver_tolerance {
            break;
        }
    }
    (iters, residual)
}

/// Constraint stage: `contacts`, limits, `qvel_free`, factor `qld` => `qvel` (the
/// constrained next velocity), contact impulses, `body_contact_force`, `qfrc_constraint`.
pub fn fwd_constraint(model: &Model, data: &mut Data) {
    let nv = model.nv;
    let opt = &model.opt;
    let dt = opt.dt;
    let ncon = data.contacts.len();

    // --- rows: three per contact, then limits and friction loss -------------------------
    for ci in 0..ncon {
        let c = data.contacts[ci];
        for (k, dir) in [c.normal, c.t1, c.t2].into_iter().enumerate() {
            point_row(model, data, 3 * ci + k, c.body, c.point, dir);
        }
        let mut target = gap_target(c.gap, dt, opt.contact_erp, opt.contact_slop);
        if let Some(advance) = c.advance {
            // The gap changes by `advance` over the step at the unconstrained velocity, but
            // the row sees only `dt J v`: the rest is the curvature of the path (a swinging
            // link, a tilting wheel), which the target takes up.
            let jv = dot(&data.efc_j[3 * ci * nv..(3 * ci + 1) * nv], &data.qvel_free);
            target -= advance / dt - jv;
        }
        data.efc_target[3 * ci] = target;
        data.efc_target[3 * ci + 1] = 0.0;
        data.efc_target[3 * ci + 2] = 0.0;
    }
    let mut nrow = 3 * ncon;
    for d in 0..nv {
        data.limit_rows[d] = 0;
        let props = model.dof[d];
        if let Some((lo, hi)) = props.range {
            let q = data.qpos[model.dof_qposadr(d)];
            // Activate when the unconstrained step could reach the limit.
            let reach = 0.01 + dt * data.qvel_free[d].abs();
            for (side, (gap, sign)) in [(q - lo, 1.0), (hi - q, -1.0)].into_iter().enumerate() {
                if gap < reach {
                    add_limit_row(model, data, nrow, d, side, gap, sign);
                    nrow += 1;
                }
            }
        }
        if props.frictionloss > 0.0 && !data.dof_sliding[d] {
            dof_row(model, data, nrow, d, 1.0, 2);
            data.efc_target[nrow] = 0.0;
            data.efc_lo[nrow] = -props.frictionloss * dt;
            data.efc_hi[nrow] = props.frictionloss * dt;
            nrow += 1;
        }
    }

    data.qvel.copy_from_slice(&data.qvel_free);
    if nrow == 0 {
        data.solver_iterations = 0;
        data.solver_rows = 0;
        data.dof_impulse.iter_mut().for_each(|i| *i = [0.0; 3]);
        data.solver_residual = 0.0;
        data.qfrc_constraint.iter_mut().for_each(|x| *x = 0.0);
        data.body_contact_force
            .iter_mut()
            .for_each(|f| *f = DVec3::ZERO);
        return;
    }

    // --- W = M^-1 J^T, the diagonal of J M^-1 J^T, friction block eigenvalues -----------
    prepare_rows(model, data, 0, nrow);
    for ci in 0..ncon {
        // Largest eigenvalue of the friction block [[a11, a12], [a12, a22]].
        let r = 3 * ci;
        let a12 = dot(
            &data.efc_j[(r + 1) * nv..(r + 2) * nv],
            &data.efc_w[(r + 2) * nv..(r + 3) * nv],
        );
        let (a11, a22) = (data.efc_diag[r + 1], data.efc_diag[r + 2]);
        let mean = 0.5 * (a11 + a22);
        let t12 = mean + (0.25 * (a11 - a22) * (a11 - a22) + a12 * a12).sqrt();
        data.efc_t12[ci] = t12;
        let wn = &data.efc_w[r * nv..(r + 1) * nv];
        data.efc_fric[ci] = [
            1.0 / t12,
            dot(&data.efc_j[(r + 1) * nv..(r + 2) * nv], wn),
            dot(&data.efc_j[(r + 2) * nv..(r + 3) * nv], wn),
        ];
    }

    // --- warm start from the previous step's impulses of the same (geom, feature) ---------
    let mut k = 0;
    for ci in 0..ncon {
        let c = data.contacts[ci];
        let key = (c.geom, c.feature);
        while k < data.contacts_prev.len()
            && (data.contacts_prev[k].geom, data.contacts_prev[k].feature) < key
        {
            k += 1;
        }
        let lam = match data.contacts_prev.get(k) {
            Some(p) if (p.geom, p.feature) == key => p.impulse,
            _ => [0.0; 3],
        };
        for (m, l) in lam.into_iter().enumerate() {
            data.efc_lambda[3 * ci + m] = l;
        }
    }
    // Joint rows from the same dof's impulse of the last step (a row that was not active
    // then starts at zero), inside this step's bounds.
    for r in 3 * ncon..nrow {
        let (d, _) = data.efc_dof[r];
        let l = data.dof_impulse[d][data.efc_slot[r] as usize];
        data.efc_lambda[r] = l.clamp(data.efc_lo[r], data.efc_hi[r]);
    }
    for r in 0..nrow {
        let l = data.efc_lambda[r];
        if l != 0.0 {
            axpy(&mut data.qvel, l, &data.efc_w[r * nv..(r + 1) * nv]);
        }
    }

    // --- sweeps; limits the solution would cross then join the active set ----------------
    let (mut iters, mut residual) = sweeps(model, data, ncon, nrow, opt.solver_iterations);
    for _ in 0..2 {
        let before = nrow;
        for d in 0..nv {
            let Some((lo, hi)) = model.dof[d].range else {
                continue;
            };
            let q = data.qpos[model.dof_qposadr(d)];
            let q_next = q + dt * data.qvel[d];
            let sides = [(q - lo, q_next - lo, 1.0), (hi - q, hi - q_next, -1.0)];
            for (side, (gap, next_gap, sign)) in sides.into_iter().enumerate() {
                let missing = data.limit_rows[d] & (1 << side) == 0;
                if next_gap < 0.0 && missing && nrow < data.efc_diag.len() {
                    add_limit_row(model, data, nrow, d, side, gap, sign);
                    data.efc_lambda[nrow] = 0.0;
                    nrow += 1;
                }
            }
        }
        if nrow == before {
            break;
        }
        prepare_rows(model, data, before, nrow);
        let (i, r) = sweeps(model, data, ncon, nrow, opt.solver_iterations);
        iters += i;
        residual = r;
    }
    data.solver_iterations = iters;
    data.solver_rows = nrow;
    data.solver_residual = residual;

    // --- readouts ---------------------------------------------------------------------------
    data.body_contact_force
        .iter_mut()
        .for_each(|f| *f = DVec3::ZERO);
    for ci in 0..ncon {
        let r = 3 * ci;
        let lam = [
            data.efc_lambda[r],
            data.efc_lambda[r + 1],
            data.efc_lambda[r + 2],
        ];
        let c = &mut data.contacts[ci];
        c.impulse = lam;
        let f = (c.normal * lam[0] + c.t1 * lam[1] + c.t2 * lam[2]) / dt;
        data.body_contact_force[c.body] += f;
    }
    data.dof_impulse.iter_mut().for_each(|i| *i = [0.0; 3]);
    for r in 3 * ncon..nrow {
        let (d, _) = data.efc_dof[r];
        data.dof_impulse[d][data.efc_slot[r] as usize] = data.efc_lambda[r];
    }
    data.qfrc_constraint.iter_mut().for_each(|x| *x = 0.0);
    for r in 0..nrow {
        let l = data.efc_lambda[r] / dt;
        if l != 0.0 {
            axpy(
                &mut data.qfrc_constraint,
                l,
                &data.efc_j[r * nv..(r + 1) * nv],
            );
        }
    }
}
