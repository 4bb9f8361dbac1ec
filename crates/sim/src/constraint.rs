//! Constraint stage: contacts with Coulomb friction, joint limits and joint friction loss,
//! solved for impulses at the velocity level by projected Gauss-Seidel (PGS).
//!
//! Each constraint row `r` has a Jacobian `J_r` and asks for a next velocity `J_r v'` that
//! meets a target (contacts: no approach beyond the gap, push-out of deep penetration;
//! friction: no slip; limits: no crossing), with the impulse in a set (normal `>= 0`,
//! friction inside the cone disk `|l_t| <= mu l_n`, friction loss in a box). With the
//! sparse factor `M = L^T D L`, each row's `z_r = D^-1/2 L^-T J_r^T` lives on its dof's path
//! to the root. A sweep updates each row in turn and keeps either the rows' velocities
//! `u = J v` current through the Delassus matrix `A = Z Z^T` (few rows), or the velocity
//! `v' = v_free + sum_r W_r l_r` through `W_r = M^-1 J_r^T` (many rows); see docs/physics.md.

use glam::DVec3;

use crate::crba;
use crate::data::{Contact, Data};
use crate::model::{Model, SolverSpace};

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

/// Fills rows `r..r + 3` of `efc_j` with the Jacobian of the velocity of world point `p`
/// on `body` along each of `dirs`, over the dofs on the body's path to the root. Each dof
/// moves the point at `S_lin + S_ang x (p - origin)` (its common-frame motion, see
/// [`crate::crba::common_frame`]), shared by the three rows.
fn contact_rows(model: &Model, data: &mut Data, r: usize, body: usize, p: DVec3, dirs: [DVec3; 3]) {
    let nv = model.nv;
    let leaf = model.body_lastdof[body];
    let rel = p - data.xpos[0];
    let rows = &mut data.efc_j[r * nv..(r + 3) * nv];
    rows.iter_mut().for_each(|x| *x = 0.0);
    for &d in model.dof_path(leaf) {
        let s = data.dof_motion_w[d];
        let v = s.lin + s.ang.cross(rel);
        for (k, dir) in dirs.iter().enumerate() {
            rows[k * nv + d] = v.dot(*dir);
        }
    }
    data.efc_leaf[r..r + 3].iter_mut().for_each(|l| *l = leaf);
}

/// Fills row `r` with `sign * e_d`; `slot` says which of the dof's impulses it is (0 lower
/// limit, 1 upper limit, 2 friction loss).
fn dof_row(model: &Model, data: &mut Data, r: usize, d: usize, sign: f64, slot: usize) {
    let nv = model.nv;
    let row = &mut data.efc_j[r * nv..(r + 1) * nv];
    row.iter_mut().for_each(|x| *x = 0.0);
    row[d] = sign;
    data.efc_leaf[r] = d;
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

/// Rows `from..to` of `Z = D^-1/2 L^-T J^T`. A row's Jacobian lives on its leaf dof's path
/// to the root, and so does its solve: the cost is the path's length squared, not `nv`
/// times the tree's depth. Consecutive rows on the same path (a contact's three) are solved
/// together.
///
/// The solve runs root-ward along the path in gather form: entry `m` of the path takes
/// its subtractions from the entries below it in a register, `u_m = J_m - sum_(p < m)
/// L_(p, m) u_p`, and is stored once (the scatter form, each entry pushing into all its
/// ancestors, stored an entry per ancestor). The subtractions come in the same order, so
/// the bits are the same.
///
/// With `stride`, the rows' `D^-1/2 z_r` also go dof-major into `efc_zt` (row `r` at
/// column `r - from`, zero elsewhere): the start of [`mobility_rows`].
fn factor_rows(model: &Model, data: &mut Data, from: usize, to: usize, stride: Option<usize>) {
    let nv = model.nv;
    let Data {
        efc_leaf,
        efc_j,
        efc_z,
        efc_zt,
        qld,
        qld_isqrt,
        efc_path_u,
        efc_path_row,
        ..
    } = data;
    if let Some(stride) = stride {
        efc_zt[..nv * stride].iter_mut().for_each(|x| *x = 0.0);
    }
    let mut r = from;
    while r < to {
        let leaf = efc_leaf[r];
        let path = model.dof_path(leaf);
        // Where row `path[p]`'s entry for column `path[m]` (m > p) sits: `row[p] + m`, with
        // `row[p] = adr - p` in wrapping arithmetic (it may go below zero; the sum does not).
        for (p, &i) in path.iter().enumerate() {
            efc_path_row[p] = model.dof_path_adr[i].wrapping_sub(p);
        }
        let rows = &efc_path_row[..path.len()];
        let k = if r + 3 <= to && efc_leaf[r + 1] == leaf && efc_leaf[r + 2] == leaf {
            3
        } else {
            1
        };
        let z = &mut efc_z[r * nv..(r + k) * nv];
        z.iter_mut().for_each(|x| *x = 0.0);
        let jr = &efc_j[r * nv..(r + k) * nv];
        let u = &mut efc_path_u[..path.len()];
        let zt = stride.map(|stride| (&mut efc_zt[..], stride, r - from));
        if k == 3 {
            solve_path::<3>(path, rows, qld, qld_isqrt, (jr, nv), u, z, zt);
        } else {
            solve_path::<1>(path, rows, qld, qld_isqrt, (jr, nv), u, z, zt);
        }
        r += k;
    }
}

/// [`factor_rows`]' solve of `K` rows on one path: `jr` holds their Jacobians (stride
/// `nv`), `z` receives `D^-1/2 u` by rows, and `zt = (efc_zt, stride, column)` the
/// dof-major `D^-1 u`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn solve_path<const K: usize>(
    path: &[usize],
    rows: &[usize],
    qld: &[f64],
    qld_isqrt: &[f64],
    (jr, nv): (&[f64], usize),
    u: &mut [[f64; 3]],
    z: &mut [f64],
    zt: Option<(&mut [f64], usize, usize)>,
) {
    let mut zt = zt;
    for (m, &i) in path.iter().enumerate() {
        let s = qld_isqrt[i];
        let mut acc: [f64; K] = std::array::from_fn(|q| jr[q * nv + i]);
        for (up, &row) in u[..m].iter().zip(rows) {
            let l = qld[row.wrapping_add(m)];
            for q in 0..K {
                acc[q] -= l * up[q];
            }
        }
        u[m][..K].copy_from_slice(&acc);
        for q in 0..K {
            z[q * nv + i] = acc[q] * s;
        }
        if let Some((zt, stride, column)) = zt.as_mut() {
            for q in 0..K {
                zt[i * *stride + *column + q] = acc[q] * s * s;
            }
        }
    }
}

/// Where the sweeps keep the rows' velocities current. With few rows (a flailing robot)
/// the Delassus matrix is small and a row's update touches `nrow` numbers; with many (a
/// robot lying on its joints' friction rows and a dozen contacts) building it costs more than
/// the sweeps it saves, and the generalized velocity, `nv` numbers, is the cheaper state.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Space {
    /// `u = J v` over the rows, updated through `A = J M^-1 J^T`.
    Constraint,
    /// `v` itself, updated through `W = M^-1 J^T`.
    Velocity,
}

impl Space {
    fn for_rows(choice: SolverSpace, nrow: usize, nv: usize) -> Space {
        match choice {
            SolverSpace::Constraint => Space::Constraint,
            SolverSpace::Velocity => Space::Velocity,
            SolverSpace::Auto if nrow <= nv => Space::Constraint,
            SolverSpace::Auto => Space::Velocity,
        }
    }
}

/// Rows `from..nrow`: their `Z` rows, regularised diagonals `|z_r|^2`, and (for contacts
/// among them) the friction block's step and couplings; then what `space` needs: the whole
/// `A` (stride `nrow`), or the new rows' `W`.
fn prepare_rows(
    model: &Model,
    data: &mut Data,
    space: Space,
    ncon: usize,
    from: usize,
    nrow: usize,
) {
    let nv = model.nv;
    let stride = (space == Space::Velocity).then(|| (nrow - from).next_multiple_of(LANES));
    factor_rows(model, data, from, nrow, stride);
    let reg = 1.0 + model.opt.regularization;
    for r in from..nrow {
        let m = data.efc_leaf[r] + 1;
        let z = &data.efc_z[r * nv..r * nv + m];
        data.efc_diag[r] = dot(z, z) * reg + 1e-14;
    }
    // Apart from the dots, so that the divisions go four to a register.
    for (inv, diag) in data.efc_inv_diag[from..nrow]
        .iter_mut()
        .zip(&data.efc_diag[from..nrow])
    {
        *inv = 1.0 / diag;
    }
    for ci in (from.div_ceil(3))..ncon {
        // Largest eigenvalue of the friction block [[a11, a12], [a12, a22]].
        let r = 3 * ci;
        let m = data.efc_leaf[r] + 1;
        let z = |k: usize| &data.efc_z[(r + k) * nv..(r + k) * nv + m];
        let (a12, a1n, a2n) = (dot(z(1), z(2)), dot(z(1), z(0)), dot(z(2), z(0)));
        let (a11, a22) = (data.efc_diag[r + 1], data.efc_diag[r + 2]);
        let mean = 0.5 * (a11 + a22);
        let t12 = mean + (0.25 * (a11 - a22) * (a11 - a22) + a12 * a12).sqrt();
        data.efc_t12[ci] = t12;
        data.efc_fric[ci] = [1.0 / t12, a1n, a2n];
    }
    match space {
        Space::Constraint => delassus(model, data, ncon, nrow),
        Space::Velocity => mobility_rows(model, data, from, nrow),
    }
}

/// `[[z_r . z_s for s in ss] for r in rs]` over the first `m` entries of rows of stride
/// `nv`: one pass loads each row once for all the pairs (a contact's three rows against
/// another's are nine dots).
#[inline(always)]
fn dots<const R: usize, const S: usize>(
    z: &[f64],
    nv: usize,
    rs: usize,
    ss: usize,
    m: usize,
) -> [[f64; S]; R] {
    let zr: [&[f64]; R] = std::array::from_fn(|i| &z[(rs + i) * nv..(rs + i) * nv + m]);
    let zs: [&[f64]; S] = std::array::from_fn(|j| &z[(ss + j) * nv..(ss + j) * nv + m]);
    let mut acc = [[0.0; S]; R];
    for k in 0..m {
        for i in 0..R {
            for j in 0..S {
                acc[i][j] += zr[i][k] * zs[j][k];
            }
        }
    }
    acc
}

/// The Delassus matrix `A = J M^-1 J^T = Z Z^T` of rows `0..nrow`, stride `nrow`; the
/// first `3 ncon` rows are contacts, three on one leaf dof each.
fn delassus(model: &Model, data: &mut Data, ncon: usize, nrow: usize) {
    let nv = model.nv;
    if data.efc_a.len() < nrow * nrow {
        data.efc_a.resize(nrow * nrow, 0.0);
    }
    let Data {
        efc_z,
        efc_leaf,
        efc_a,
        ..
    } = data;
    // `z_r` is zero off its leaf dof's path, so `A_rs` is a contiguous dot product up to
    // the deepest dof the two paths share (rows on two legs meet at the base). The
    // entries left out are products with zero.
    let len = |r: usize, s: usize| model.dof_meet[efc_leaf[r] * nv + efc_leaf[s]];
    let mut put = |r: usize, s: usize, v: f64| {
        efc_a[r * nrow + s] = v;
        efc_a[s * nrow + r] = v;
    };
    // Contact against contact, three rows by three.
    for ci in 0..ncon {
        for cj in 0..=ci {
            let (r, s) = (3 * ci, 3 * cj);
            let block = dots::<3, 3>(efc_z, nv, r, s, len(r, s));
            for (i, row) in block.iter().enumerate() {
                for (j, &v) in row.iter().enumerate() {
                    put(r + i, s + j, v);
                }
            }
        }
    }
    // Each joint row against the contacts and the joint rows before it.
    for r in 3 * ncon..nrow {
        for cj in 0..ncon {
            let s = 3 * cj;
            let [block] = dots::<1, 3>(efc_z, nv, r, s, len(r, s));
            for (j, &v) in block.iter().enumerate() {
                put(r, s + j, v);
            }
        }
        for s in 3 * ncon..=r {
            put(r, s, dots::<1, 1>(efc_z, nv, r, s, len(r, s))[0][0]);
        }
    }
}

/// Rows [`mobility_rows`] solves together (an AVX-512 register of `f64`).
pub(crate) const LANES: usize = 8;

/// `W_r = M^-1 J_r^T = L^-1 D^-1/2 z_r` for rows `from..nrow`: the root-down half of the
/// solve, all rows at once (dof-major, so the inner loops run over rows and vectorise).
fn mobility_rows(model: &Model, data: &mut Data, from: usize, nrow: usize) {
    let nv = model.nv;
    let n = nrow - from;
    // Whole registers per dof: the padding rows are zero and stay so. `factor_rows` left
    // `D^-1/2 Z` there, dof-major.
    let stride = n.next_multiple_of(LANES);
    let x = &mut data.efc_zt[..nv * stride];
    for i in 0..nv {
        let row = &data.qld[model.dof_path_adr[i]..model.dof_path_adr[i + 1]];
        let ancestors = row[1..].iter().zip(&model.dof_path(i)[1..]);
        let (lo, hi) = x.split_at_mut(i * stride);
        // Eight rows at a time, all of dof i's ancestors subtracted in registers before one
        // store: a pass per ancestor stored each entry once per ancestor (the same
        // subtractions in the same order, so the same bits).
        for (c, chunk) in hi[..stride].chunks_exact_mut(LANES).enumerate() {
            let k = c * LANES;
            let mut acc: [f64; LANES] = (&*chunk).try_into().unwrap();
            for (l, &j) in ancestors.clone() {
                let at = j * stride + k;
                let xj: &[f64; LANES] = lo[at..at + LANES].try_into().unwrap();
                for t in 0..LANES {
                    acc[t] -= l * xj[t];
                }
            }
            chunk.copy_from_slice(&acc);
        }
    }
    transpose_into(
        x,
        stride,
        n,
        nv,
        &mut data.efc_w[from * nv..(from + n) * nv],
    );
}

/// `w[r * nv + d] = x[d * stride + r]` for `r < n`, `d < nv`: the dof-major rows back into
/// row-major order. Four-by-four tiles, each read as four rows of `x` and written as four of
/// `w`: element by element, every read of `x` fell on another cache line and the copy
/// held a quarter of standing's row preparation.
#[inline]
fn transpose_into(x: &[f64], stride: usize, n: usize, nv: usize, w: &mut [f64]) {
    const T: usize = 4;
    let (n4, nv4) = (n - n % T, nv - nv % T);
    for r in (0..n4).step_by(T) {
        for d in (0..nv4).step_by(T) {
            let tile: [[f64; T]; T] =
                std::array::from_fn(|i| x[(d + i) * stride + r..][..T].try_into().unwrap());
            for j in 0..T {
                let out: &mut [f64; T] = (&mut w[(r + j) * nv + d..][..T]).try_into().unwrap();
                *out = std::array::from_fn(|i| tile[i][j]);
            }
        }
        for d in nv4..nv {
            for j in 0..T {
                w[(r + j) * nv + d] = x[d * stride + r + j];
            }
        }
    }
    for r in n4..n {
        for d in 0..nv {
            w[r * nv + d] = x[d * stride + r];
        }
    }
}

/// The sweeps' view of the rows' velocities (see [`Space`]).
trait RowVelocities {
    /// `J_r v` of joint row `r` (`J_r = sign e_dof`).
    fn get(&self, r: usize) -> f64;
    /// The velocities of rows `r..r + 3` (a contact's normal and friction rows).
    fn get3(&self, r: usize) -> [f64; 3];
    /// Row `r`'s impulse changed by `dl`.
    fn add(&mut self, r: usize, dl: f64);
    /// The impulses of rows `r..r + 3` changed by `dl`.
    fn add3(&mut self, r: usize, dl: [f64; 3]);
}

/// `state += sum_k dl[k] m_(r + k)`, with `m` stored by rows of the state's length (one row
/// or a contact's three in one pass).
#[inline]
fn add_rows(state: &mut [f64], m: &[f64], r: usize, dl: &[f64]) {
    let n = state.len();
    let row = |k: usize| &m[(r + k) * n..(r + k + 1) * n];
    match *dl {
        [d] => axpy(state, d, row(0)),
        [d0, d1, d2] => axpy3(state, [d0, d1, d2], row(0), row(1), row(2)),
        _ => unreachable!("one row or a contact's three"),
    }
}

/// Constraint space: `u = J v`, moved along the columns of `A`.
struct ConstraintVelocities<'a> {
    a: &'a [f64],
    u: &'a mut [f64],
}

impl RowVelocities for ConstraintVelocities<'_> {
    #[inline]
    fn get(&self, r: usize) -> f64 {
        self.u[r]
    }
    #[inline]
    fn get3(&self, r: usize) -> [f64; 3] {
        [self.u[r], self.u[r + 1], self.u[r + 2]]
    }
    // A is symmetric: its rows are the columns an update moves u along.
    #[inline]
    fn add(&mut self, r: usize, dl: f64) {
        add_rows(self.u, self.a, r, &[dl]);
    }
    #[inline]
    fn add3(&mut self, r: usize, dl: [f64; 3]) {
        add_rows(self.u, self.a, r, &dl);
    }
}

/// Velocity space: `v`, moved along `W`; a contact row's velocity is a dot product over its
/// path, a joint row's one entry of `v`.
struct GeneralizedVelocities<'a> {
    j: &'a [f64],
    w: &'a [f64],
    leaf: &'a [usize],
    dof: &'a [(usize, f64)],
    v: &'a mut [f64],
}

impl RowVelocities for GeneralizedVelocities<'_> {
    #[inline]
    fn get(&self, r: usize) -> f64 {
        let (d, sign) = self.dof[r];
        sign * self.v[d]
    }
    #[inline]
    fn get3(&self, r: usize) -> [f64; 3] {
        let (nv, m) = (self.v.len(), self.leaf[r] + 1);
        let row = |k: usize| &self.j[(r + k) * nv..(r + k) * nv + m];
        let v = &self.v[..m];
        [dot(row(0), v), dot(row(1), v), dot(row(2), v)]
    }
    #[inline]
    fn add(&mut self, r: usize, dl: f64) {
        add_rows(self.v, self.w, r, &[dl]);
    }
    #[inline]
    fn add3(&mut self, r: usize, dl: [f64; 3]) {
        add_rows(self.v, self.w, r, &dl);
    }
}

/// Sets the sweeps' state from the impulses: `u = J v_free + A lambda` (constraint space)
/// or `v = v_free + W lambda` (velocity space).
fn warm_start(model: &Model, data: &mut Data, space: Space, nrow: usize) {
    let nv = model.nv;
    match space {
        Space::Constraint => {
            for r in 0..nrow {
                let m = data.efc_leaf[r] + 1;
                let jv = dot(&data.efc_j[r * nv..r * nv + m], &data.qvel_free[..m]);
                let al = dot(
                    &data.efc_a[r * nrow..(r + 1) * nrow],
                    &data.efc_lambda[..nrow],
                );
                data.efc_u[r] = jv + al;
            }
        }
        Space::Velocity => {
            data.qvel.copy_from_slice(&data.qvel_free);
            for r in 0..nrow {
                let l = data.efc_lambda[r];
                if l != 0.0 {
                    axpy(&mut data.qvel, l, &data.efc_w[r * nv..(r + 1) * nv]);
                }
            }
        }
    }
}

/// Projected Gauss-Seidel sweeps over `nrow` rows (the first `3 ncon` are contacts) in
/// `space`. Returns the sweeps used and the last residual: the largest velocity change
/// (m/s or rad/s) any row's update made in the last sweep.
fn sweeps(
    model: &Model,
    data: &mut Data,
    space: Space,
    ncon: usize,
    nrow: usize,
    max_sweeps: usize,
) -> (usize, f64) {
    let Data {
        efc_j,
        efc_dof,
        efc_w,
        efc_a,
        efc_u,
        efc_leaf,
        qvel,
        efc_diag,
        efc_lambda,
        efc_target,
        efc_lo,
        efc_hi,
        efc_t12,
        efc_fric,
        efc_inv_diag,
        contacts,
        ..
    } = data;
    let rows = Rows {
        diag: efc_diag,
        inv_diag: efc_inv_diag,
        lambda: efc_lambda,
        target: efc_target,
        lo: efc_lo,
        hi: efc_hi,
        t12: efc_t12,
        fric: efc_fric,
        contacts,
    };
    let tolerance = model.opt.solver_tolerance;
    match space {
        Space::Constraint => {
            let mut vel = ConstraintVelocities {
                a: &efc_a[..nrow * nrow],
                u: &mut efc_u[..nrow],
            };
            sweep_rows(rows, &mut vel, ncon, nrow, max_sweeps, tolerance)
        }
        Space::Velocity => {
            let mut vel = GeneralizedVelocities {
                j: efc_j,
                w: efc_w,
                leaf: efc_leaf,
                dof: efc_dof,
                v: qvel,
            };
            sweep_rows(rows, &mut vel, ncon, nrow, max_sweeps, tolerance)
        }
    }
}

/// What the sweeps read and write of the rows.
struct Rows<'a> {
    diag: &'a [f64],
    inv_diag: &'a [f64],
    lambda: &'a mut [f64],
    target: &'a [f64],
    lo: &'a [f64],
    hi: &'a [f64],
    t12: &'a [f64],
    fric: &'a [[f64; 3]],
    contacts: &'a [Contact],
}

/// The sweeps themselves, the same in either space (`vel` reads and moves the rows' velocities).
fn sweep_rows(
    rows: Rows,
    vel: &mut impl RowVelocities,
    ncon: usize,
    nrow: usize,
    max_sweeps: usize,
    tolerance: f64,
) -> (usize, f64) {
    let Rows {
        diag,
        inv_diag,
        lambda,
        target,
        lo,
        hi,
        t12,
        fric,
        contacts,
    } = rows;
    let mut iters = 0;
    let mut residual = 0.0;
    for _ in 0..max_sweeps.max(1) {
        iters += 1;
        residual = 0.0f64;
        for ci in 0..ncon {
            let r = 3 * ci;
            let [vn, v1, v2] = vel.get3(r);
            // Normal: l_n <- max(0, l_n - (J_n v - target) / A_nn).
            let ln_old = lambda[r];
            let ln = (ln_old - (vn - target[r]) * inv_diag[r]).max(0.0);
            let dn = ln - ln_old;
            residual = residual.max(dn.abs() * diag[r]);
            // The friction rows see the normal update through the block's couplings (the
            // same velocities a fresh product would give, without a pass over the state).
            let [step, a1n, a2n] = fric[ci];
            let (v1, v2) = (v1 + a1n * dn, v2 + a2n * dn);
            // Friction: a step against the slip velocity, then projection onto the disk. The
            // step is isotropic (1 / largest eigenvalue of the 2x2 block) so that a sliding
            // contact's fixed point has its friction exactly opposite to its slip, as Coulomb's
            // law says; the block's own metric would skew it.
            let bound = contacts[ci].friction * ln;
            let (o1, o2) = (lambda[r + 1], lambda[r + 2]);
            let (mut l1, mut l2) = (o1 - v1 * step, o2 - v2 * step);
            let norm = (l1 * l1 + l2 * l2).sqrt();
            if norm > bound {
                let s = if norm > 0.0 { bound / norm } else { 0.0 };
                l1 *= s;
                l2 *= s;
            }
            let (d1, d2) = (l1 - o1, l2 - o2);
            if dn != 0.0 || d1 != 0.0 || d2 != 0.0 {
                vel.add3(r, [dn, d1, d2]);
            }
            lambda[r] = ln;
            lambda[r + 1] = l1;
            lambda[r + 2] = l2;
            residual = residual.max((d1.abs() + d2.abs()) * t12[ci]);
        }
        for r in 3 * ncon..nrow {
            let old = lambda[r];
            let l = (old - (vel.get(r) - target[r]) * inv_diag[r]).clamp(lo[r], hi[r]);
            let dl = l - old;
            if dl != 0.0 {
                vel.add(r, dl);
                lambda[r] = l;
                residual = residual.max(dl.abs() * diag[r]);
            }
        }
        if residual < tolerance {
            break;
        }
    }
    (iters, residual)
}

/// `qfrc_constraint = J^T lambda / dt`, and in constraint space the constrained next
/// velocity `qvel = qvel_free + M^-1 J^T lambda` (velocity space keeps `qvel` current).
fn constrained_velocity(model: &Model, data: &mut Data, space: Space, nrow: usize) {
    let nv = model.nv;
    // `out = sum_r lambda_r rows_r` over rows stored with stride `nv`, each zero past its leaf.
    let weighted_sum = |out: &mut [f64], rows: &[f64], lambda: &[f64], leaf: &[usize]| {
        out.iter_mut().for_each(|x| *x = 0.0);
        for r in 0..nrow {
            if lambda[r] != 0.0 {
                let m = leaf[r] + 1;
                axpy(&mut out[..m], lambda[r], &rows[r * nv..r * nv + m]);
            }
        }
    };
    weighted_sum(
        &mut data.qfrc_constraint,
        &data.efc_j,
        &data.efc_lambda,
        &data.efc_leaf,
    );
    if space == Space::Constraint {
        // M^-1 J^T lambda = L^-1 D^-1/2 Z^T lambda: the rows' Z already hold the leaves-up
        // half of the solve.
        weighted_sum(
            &mut data.qvel,
            &data.efc_z,
            &data.efc_lambda,
            &data.efc_leaf,
        );
        let y = &mut data.qvel;
        for d in 0..nv {
            y[d] *= data.qld_isqrt[d];
        }
        crba::solve_down(model, &data.qld, y);
        for d in 0..nv {
            y[d] += data.qvel_free[d];
        }
    }
    let dt = model.opt.dt;
    data.qfrc_constraint.iter_mut().for_each(|x| *x /= dt);
}

/// Constraint stage (after [`crate::forward::fwd_smooth`]): `contacts`, limits, `qvel_free`,
/// factor `qld` => `qvel` (the constrained next velocity), contact impulses,
/// `body_contact_force`, `qfrc_constraint`.
///
/// Speculative contacts whose gap is at least the contact margin and which the free step
/// would not close are left out of the solve; after it, any that the solved velocity
/// would close join, and the solve runs again from its own impulses. In the flailing and
/// training scenes a quarter to a third of the contacts are such, and about one in twenty
/// of them ends with an impulse: leaving the rest out gives the same solution (an inactive
/// constraint does not change it) for fewer rows.
pub fn fwd_constraint(model: &Model, data: &mut Data) {
    warm_start_contacts(data);
    let mut ncon = if model.opt.defer_speculative_contacts {
        defer_speculative(model, data)
    } else {
        data.contacts.len()
    };
    loop {
        solve_included(model, data, ncon);
        let more = include_violated(model, data, ncon);
        if more == ncon {
            break;
        }
        ncon = more;
    }
    for c in &mut data.contacts[ncon..] {
        c.impulse = [0.0; 3];
    }
    // Warm starting and the second collision pass match contacts by (geom, feature) in
    // sorted order.
    data.contacts.sort_unstable_by_key(|c| (c.geom, c.feature));
}

/// Each contact's `impulse` from the previous step's contact of the same (geom, feature),
/// or zero: the solve's warm start. Both lists are sorted by that key.
fn warm_start_contacts(data: &mut Data) {
    let mut k = 0;
    let prev = &data.contacts_prev;
    for c in &mut data.contacts {
        let key = (c.geom, c.feature);
        while k < prev.len() && (prev[k].geom, prev[k].feature) < key {
            k += 1;
        }
        c.impulse = match prev.get(k) {
            Some(p) if (p.geom, p.feature) == key => p.impulse,
            _ => [0.0; 3],
        };
    }
}

/// The normal row's velocity `J_n v` of contact `c`, and its target (see
/// [`fwd_constraint`]'s rows).
fn normal_row(model: &Model, data: &Data, c: &Contact, v: &[f64]) -> (f64, f64) {
    let rel = c.point - data.xpos[0];
    let leaf = model.body_lastdof[c.body];
    let (mut jv, mut jv_adv) = (0.0, 0.0);
    let v_adv = prediction_velocity(data, c);
    for &d in model.dof_path(leaf) {
        let s = data.dof_motion_w[d];
        let j = (s.lin + s.ang.cross(rel)).dot(c.normal);
        jv += j * v[d];
        jv_adv += j * v_adv[d];
    }
    (jv, normal_target(model, c, || jv_adv))
}

/// The velocity contact `c`'s `advance` was predicted with.
fn prediction_velocity<'a>(data: &'a Data, c: &Contact) -> &'a [f64] {
    if c.second_pass {
        &data.qvel_pred
    } else {
        &data.qvel_free
    }
}

/// Target of contact `c`'s normal row; `jv_pred` gives `J_n` times its
/// [`prediction_velocity`]. The gap changes by `advance` over the step at that velocity, but
/// the row sees only `dt J v`: the rest is the curvature of the path (a swinging link, a
/// tilting wheel), which the target takes up.
fn normal_target(model: &Model, c: &Contact, jv_pred: impl FnOnce() -> f64) -> f64 {
    let opt = &model.opt;
    let mut target = gap_target(c.gap, opt.dt, opt.contact_erp, opt.contact_slop);
    if let Some(advance) = c.advance {
        target -= advance / opt.dt - jv_pred();
    }
    target
}

/// Moves the contacts the solve can leave out (gap at least the margin, and the free
/// velocity meets their normal row) behind the others; returns how many stay in.
fn defer_speculative(model: &Model, data: &mut Data) -> usize {
    let mut ncon = 0;
    for ci in 0..data.contacts.len() {
        let c = data.contacts[ci];
        let keep = c.gap < model.opt.contact_margin || {
            let (jv, target) = normal_row(model, data, &c, &data.qvel_free);
            jv < target
        };
        if keep {
            data.contacts.swap(ncon, ci);
            ncon += 1;
        }
    }
    ncon
}

/// Moves the left-out contacts whose normal row the solved velocity `qvel` violates next
/// to the included ones; returns the new number included.
fn include_violated(model: &Model, data: &mut Data, included: usize) -> usize {
    let mut ncon = included;
    for ci in included..data.contacts.len() {
        let c = data.contacts[ci];
        let (jv, target) = normal_row(model, data, &c, &data.qvel);
        if jv < target {
            data.contacts.swap(ncon, ci);
            ncon += 1;
        }
    }
    ncon
}

/// The solve over contacts `..ncon` (warm-started from their `impulse`), limits and friction
/// loss.
fn solve_included(model: &Model, data: &mut Data, ncon: usize) {
    let nv = model.nv;
    let opt = &model.opt;
    let dt = opt.dt;

    // --- rows: three per contact, then limits and friction loss -------------------------
    for ci in 0..ncon {
        let c = data.contacts[ci];
        contact_rows(model, data, 3 * ci, c.body, c.point, [c.normal, c.t1, c.t2]);
        let target = normal_target(model, &c, || {
            dot(
                &data.efc_j[3 * ci * nv..(3 * ci + 1) * nv],
                prediction_velocity(data, &c),
            )
        });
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

    // --- rows factored; the Delassus matrix (constraint space) or W (velocity space) --------
    for d in 0..nv {
        data.qld_isqrt[d] = data.qld[model.dof_path_adr[d]];
    }
    // A pass of its own, so that the roots and divisions go four to a register.
    data.qld_isqrt.iter_mut().for_each(|x| *x = 1.0 / x.sqrt());
    let space = Space::for_rows(opt.solver_space, nrow, nv);
    prepare_rows(model, data, space, ncon, 0, nrow);

    // --- warm start: the contacts' impulses (the last step's, or the last solve's) --------
    for ci in 0..ncon {
        let lam = data.contacts[ci].impulse;
        data.efc_lambda[3 * ci..3 * ci + 3].copy_from_slice(&lam);
    }
    // Joint rows from the same dof's impulse of the last step (a row that was not active
    // then starts at zero), inside this step's bounds.
    for r in 3 * ncon..nrow {
        let (d, _) = data.efc_dof[r];
        let l = data.dof_impulse[d][data.efc_slot[r] as usize];
        data.efc_lambda[r] = l.clamp(data.efc_lo[r], data.efc_hi[r]);
    }
    warm_start(model, data, space, nrow);

    // --- sweeps; limits the solution would cross then join the active set ----------------
    let (mut iters, mut residual) = sweeps(model, data, space, ncon, nrow, opt.solver_iterations);
    constrained_velocity(model, data, space, nrow);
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
        prepare_rows(model, data, space, ncon, before, nrow);
        if space == Space::Constraint {
            // A's stride changed: the row velocities start over from the impulses.
            warm_start(model, data, space, nrow);
        }
        let (i, r) = sweeps(model, data, space, ncon, nrow, opt.solver_iterations);
        iters += i;
        residual = r;
        constrained_velocity(model, data, space, nrow);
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
}

#[cfg(test)]
mod tests {
    use super::transpose_into;

    /// The tiles and both tails (rows and dofs not multiples of four) against the plain
    /// element-by-element transpose.
    #[test]
    fn tiled_transpose_matches_plain() {
        for (n, nv, stride) in [(0, 5, 3), (3, 3, 3), (4, 4, 4), (9, 18, 11), (13, 22, 16)] {
            let x: Vec<f64> = (0..nv * stride).map(|i| i as f64 * 0.5 - 3.0).collect();
            let mut w = vec![f64::NAN; n * nv];
            transpose_into(&x, stride, n, nv, &mut w);
            for r in 0..n {
                for d in 0..nv {
                    assert_eq!(
                        w[r * nv + d],
                        x[d * stride + r],
                        "n {n} nv {nv} r {r} d {d}"
                    );
                }
            }
        }
    }
}
