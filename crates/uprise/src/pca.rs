//! Principal component analysis of samples in rows (one row per episode: its flattened
//! action sequence): the leading eigenpairs of the `d x d` sample covariance when `d <= n`,
//! else of the `n x n` Gram matrix, which has the same non-zero eigenvalues (components are
//! then recovered as `X^T u / sqrt((n - 1) lambda)`). The matrix products run on `gemm`; the
//! eigenpairs come from cyclic Jacobi on small matrices and from subspace iteration with
//! Rayleigh-Ritz on large ones (only the leading two are plotted, so a full decomposition of a
//! 4000 x 4000 matrix would be wasted). Variances are normalised by `n - 1`, as
//! scikit-learn's `explained_variance_`.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uprise_learn::mlp::matmul;

/// A fitted PCA: the mean, the leading components and the variance along each.
#[derive(Clone, Debug)]
pub struct Pca {
    /// Mean of each coordinate, `[dim]`.
    pub mean: Vec<f64>,
    /// Variance along each kept component, largest first.
    pub variances: Vec<f64>,
    /// Unit components, `[k][dim]`, signed so that the largest entry is positive.
    pub components: Vec<Vec<f64>>,
    /// Total variance (trace of the sample covariance).
    pub total_variance: f64,
}

impl Pca {
    /// Fits the `k` leading components of the `n` rows of `x` (`[n][d]`).
    pub fn fit(x: &[f32], n: usize, d: usize, k: usize) -> Result<Pca, String> {
        if n < 2 || d == 0 {
            return Err(format!(
                "PCA needs at least 2 samples of dimension >= 1, got {n} x {d}"
            ));
        }
        if x.len() != n * d {
            return Err(format!("PCA: {} values for {n} x {d} samples", x.len()));
        }
        let k = k.min(n.min(d));
        let mut mean = vec![0.0f64; d];
        for row in x.chunks_exact(d) {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += *v as f64;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        // Centred samples, row-major `[n][d]`.
        let xc: Vec<f64> = x
            .iter()
            .enumerate()
            .map(|(i, v)| *v as f64 - mean[i % d])
            .collect();
        let denom = (n - 1) as f64;
        let total_variance = xc.iter().map(|v| v * v).sum::<f64>() / denom;
        let gram = d > n;
        let size = if gram { n } else { d };
        let mut m = vec![0.0; size * size];
        if gram {
            // Xc Xc^T: rhs is Xc^T, element (j, i) at j + i d.
            product(
                &mut m,
                (size, size, d),
                &xc,
                (d as isize, 1),
                &xc,
                (1, d as isize),
            );
        } else {
            // Xc^T Xc: lhs is Xc^T, element (i, j) at i + j d.
            product(
                &mut m,
                (size, size, n),
                &xc,
                (1, d as isize),
                &xc,
                (d as isize, 1),
            );
        }
        let (values, vectors) = leading_eigenpairs(&m, size, k)?;
        let mut variances = Vec::with_capacity(k);
        let mut components = Vec::with_capacity(k);
        for (lambda, u) in values.into_iter().zip(vectors) {
            let lambda = lambda.max(0.0);
            let mut v: Vec<f64> = if gram {
                // v = Xc^T u / |Xc^T u|, |Xc^T u| = sqrt(lambda_gram).
                let norm = lambda.sqrt();
                (0..d)
                    .map(|j| {
                        let dot: f64 = (0..n).map(|i| xc[i * d + j] * u[i]).sum();
                        if norm > 0.0 {
                            dot / norm
                        } else {
                            0.0
                        }
                    })
                    .collect()
            } else {
                u
            };
            let big = v
                .iter()
                .cloned()
                .fold(0.0f64, |a, b| if b.abs() > a.abs() { b } else { a });
            if big < 0.0 {
                v.iter_mut().for_each(|x| *x = -*x);
            }
            variances.push(lambda / denom);
            components.push(v);
        }
        Ok(Pca {
            mean,
            variances,
            components,
            total_variance,
        })
    }

    /// Coordinates of `row` (`[dim]`) on the kept components.
    pub fn project(&self, row: &[f32]) -> Vec<f64> {
        self.components
            .iter()
            .map(|c| {
                c.iter()
                    .zip(row)
                    .zip(&self.mean)
                    .map(|((c, x), m)| c * (*x as f64 - m))
                    .sum()
            })
            .collect()
    }

    /// Fraction of the total variance on component `i`.
    pub fn explained_ratio(&self, i: usize) -> f64 {
        if self.total_variance > 0.0 {
            self.variances[i] / self.total_variance
        } else {
            0.0
        }
    }
}

/// `dst = lhs * rhs` with `(m, n, k)` the shapes and the operands' (row, column) strides.
fn product(
    dst: &mut [f64],
    (m, n, k): (usize, usize, usize),
    lhs: &[f64],
    lhs_strides: (isize, isize),
    rhs: &[f64],
    rhs_strides: (isize, isize),
) {
    matmul(m, n, k, dst, false, lhs, lhs_strides, rhs, rhs_strides);
}

/// Every eigenpair of the symmetric `p x p` matrix `a` (row-major; destroyed) by cyclic
/// Jacobi rotations: eigenvalues largest first, eigenvectors as the columns of the returned
/// row-major `p x p` matrix.
fn jacobi_eigen(a: &mut [f64], p: usize) -> (Vec<f64>, Vec<f64>) {
    let mut v = vec![0.0; p * p];
    for i in 0..p {
        v[i * p + i] = 1.0;
    }
    for _sweep in 0..100 {
        let off: f64 = (0..p)
            .flat_map(|i| (0..p).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i * p + j] * a[i * p + j])
            .sum();
        let diag: f64 = (0..p).map(|i| a[i * p + i] * a[i * p + i]).sum();
        if off <= 1e-30 * diag || off == 0.0 {
            break;
        }
        for i in 0..p {
            for j in i + 1..p {
                let aij = a[i * p + j];
                if aij == 0.0 {
                    continue;
                }
                // The rotation that zeroes a_ij (Numerical Recipes' form, small angle).
                let theta = (a[j * p + j] - a[i * p + i]) / (2.0 * aij);
                let sign = if theta >= 0.0 { 1.0 } else { -1.0 };
                let t = sign / (theta.abs() + (theta * theta + 1.0).sqrt());
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                // A <- J^T A J (columns, then rows: A is symmetric), V <- V J.
                rotate(a, (p, 1), p, i, j, c, s);
                rotate(a, (1, p), p, i, j, c, s);
                rotate(&mut v, (p, 1), p, i, j, c, s);
            }
        }
    }
    let mut order: Vec<usize> = (0..p).collect();
    order.sort_by(|&x, &y| a[y * p + y].total_cmp(&a[x * p + x]));
    let values = order.iter().map(|&i| a[i * p + i]).collect();
    let mut vectors = vec![0.0; p * p];
    for (new, &old) in order.iter().enumerate() {
        for r in 0..p {
            vectors[r * p + new] = v[r * p + old];
        }
    }
    (values, vectors)
}

/// The plane rotation `(x_i, x_j) <- (c x_i - s x_j, s x_i + c x_j)` applied to lines `i`
/// and `j` of the `n`-long lines of `m`: with strides `(n, 1)` to its columns, with `(1, n)`
/// to its rows.
fn rotate(
    m: &mut [f64],
    (along, across): (usize, usize),
    n: usize,
    i: usize,
    j: usize,
    c: f64,
    s: f64,
) {
    for r in 0..n {
        let (ki, kj) = (r * along + i * across, r * along + j * across);
        let (xi, xj) = (m[ki], m[kj]);
        m[ki] = c * xi - s * xj;
        m[kj] = s * xi + c * xj;
    }
}

/// Orthonormalises the `p` columns of the row-major `s x p` matrix `v` in place (modified
/// Gram-Schmidt, twice for rounding); a column that falls into the span of the earlier ones
/// (a matrix of rank below `p`) is replaced by a random direction.
fn orthonormalise(v: &mut [f64], s: usize, p: usize, rng: &mut ChaCha8Rng) {
    for c in 0..p {
        let norm_of = |v: &[f64]| {
            (0..s)
                .map(|r| v[r * p + c] * v[r * p + c])
                .sum::<f64>()
                .sqrt()
        };
        for attempt in 0..4 {
            let before = norm_of(v);
            for _ in 0..2 {
                for q in 0..c {
                    let dot: f64 = (0..s).map(|r| v[r * p + c] * v[r * p + q]).sum();
                    for r in 0..s {
                        v[r * p + c] -= dot * v[r * p + q];
                    }
                }
            }
            let norm = norm_of(v);
            if norm > 1e-10 * before && norm > 0.0 || attempt == 3 {
                for r in 0..s {
                    v[r * p + c] /= norm.max(f64::MIN_POSITIVE);
                }
                break;
            }
            for r in 0..s {
                v[r * p + c] = rng.random::<f64>() - 0.5;
            }
        }
    }
}

/// The `k` largest eigenvalues of the symmetric `s x s` matrix `m` (row-major) and their
/// unit eigenvectors. Up to 48 rows, all of them by Jacobi; beyond, subspace iteration on
/// `k + 10` vectors with a Rayleigh-Ritz step each iteration, until each wanted pair's
/// residual `|M x - theta x|` is below 1e-10 of the largest eigenvalue.
fn leading_eigenpairs(m: &[f64], s: usize, k: usize) -> Result<(Vec<f64>, Vec<Vec<f64>>), String> {
    let column = |v: &[f64], p: usize, c: usize| (0..s).map(|r| v[r * p + c]).collect::<Vec<_>>();
    if s <= 48 {
        let mut a = m.to_vec();
        let (values, vectors) = jacobi_eigen(&mut a, s);
        let vecs = (0..k).map(|c| column(&vectors, s, c)).collect();
        return Ok((values[..k].to_vec(), vecs));
    }
    let p = (k + 10).min(s);
    let mut rng = ChaCha8Rng::seed_from_u64(0x5ca1e);
    let mut v: Vec<f64> = (0..s * p).map(|_| rng.random::<f64>() - 0.5).collect();
    orthonormalise(&mut v, s, p, &mut rng);
    let (mut y, mut x, mut mx) = (vec![0.0; s * p], vec![0.0; s * p], vec![0.0; s * p]);
    let (si, pi) = (s as isize, p as isize);
    let mut h = vec![0.0; p * p];
    const MAX_ITERATIONS: usize = 5000;
    for _ in 0..MAX_ITERATIONS {
        product(&mut y, (s, p, s), m, (si, 1), &v, (pi, 1));
        // H = V^T M V, symmetrised against rounding.
        product(&mut h, (p, p, s), &v, (1, pi), &y, (pi, 1));
        for i in 0..p {
            for j in 0..i {
                let mean = 0.5 * (h[i * p + j] + h[j * p + i]);
                h[i * p + j] = mean;
                h[j * p + i] = mean;
            }
        }
        let (theta, rot) = jacobi_eigen(&mut h, p);
        // Ritz vectors X = V S and their images M X = Y S.
        product(&mut x, (s, p, p), &v, (pi, 1), &rot, (pi, 1));
        product(&mut mx, (s, p, p), &y, (pi, 1), &rot, (pi, 1));
        let scale = theta[0].abs();
        let converged = scale == 0.0
            || (0..k).all(|c| {
                let r2: f64 = (0..s)
                    .map(|r| (mx[r * p + c] - theta[c] * x[r * p + c]).powi(2))
                    .sum();
                r2.sqrt() <= 1e-10 * scale
            });
        if converged {
            let vecs = (0..k).map(|c| column(&x, p, c)).collect();
            return Ok((theta[..k].to_vec(), vecs));
        }
        // The power step on the rotated basis.
        v.copy_from_slice(&mx);
        orthonormalise(&mut v, s, p, &mut rng);
    }
    Err(format!(
        "PCA: the leading {k} eigenpairs of a {s} x {s} matrix did not converge in {MAX_ITERATIONS} iterations"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    /// `k` orthonormal vectors in `d` dimensions (Gram-Schmidt of Gaussian vectors).
    fn orthonormal(k: usize, d: usize, rng: &mut ChaCha8Rng) -> Vec<Vec<f64>> {
        let mut out: Vec<Vec<f64>> = Vec::new();
        while out.len() < k {
            let mut v: Vec<f64> = (0..d).map(|_| StandardNormal.sample(rng)).collect();
            for q in &out {
                let dot: f64 = v.iter().zip(q).map(|(a, b)| a * b).sum();
                v.iter_mut().zip(q).for_each(|(a, b)| *a -= dot * b);
            }
            let norm = v.iter().map(|a| a * a).sum::<f64>().sqrt();
            v.iter_mut().for_each(|a| *a /= norm);
            out.push(v);
        }
        out
    }

    /// `n` samples whose sample covariance is exactly `sum_i var_i v_i v_i^T`: scores along
    /// `v_i` are orthogonal zero-mean cosines (a discrete Fourier basis), scaled.
    fn exact_samples(n: usize, d: usize, vars: &[f64], seed: u64) -> (Vec<f32>, Vec<Vec<f64>>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let dirs = orthonormal(vars.len(), d, &mut rng);
        let offset: Vec<f64> = (0..d).map(|j| 0.3 * j as f64 - 1.0).collect();
        let mut x = vec![0.0f32; n * d];
        for i in 0..n {
            for (c, (var, v)) in vars.iter().zip(&dirs).enumerate() {
                // sum_i cos^2 = n / 2 for frequencies 1..n/2, so the score variance is var.
                let f = (c + 1) as f64;
                let score = (2.0 * (n - 1) as f64 * var / n as f64).sqrt()
                    * (2.0 * std::f64::consts::PI * f * i as f64 / n as f64).cos();
                for j in 0..d {
                    x[i * d + j] += (score * v[j]) as f32;
                }
            }
            for j in 0..d {
                x[i * d + j] += offset[j] as f32;
            }
        }
        (x, dirs)
    }

    fn check(pca: &Pca, vars: &[f64], dirs: &[Vec<f64>]) {
        for (i, want) in vars.iter().enumerate() {
            let got = pca.variances[i];
            assert!(
                ((got - want) / want).abs() < 0.01,
                "PC{} variance {got} vs {want}",
                i + 1
            );
            let cos: f64 = pca.components[i]
                .iter()
                .zip(&dirs[i])
                .map(|(a, b)| a * b)
                .sum();
            assert!(
                cos.abs() > 0.999,
                "PC{} direction off: |cos| {}",
                i + 1,
                cos
            );
        }
    }

    #[test]
    fn recovers_known_variances_with_more_samples_than_dimensions() {
        // The paper's ED numbers (PC1 20.91, PC2 9.72) and three smaller ones.
        let vars = [20.91, 9.72, 3.0, 1.0, 0.25];
        let (x, dirs) = exact_samples(400, 12, &vars, 1);
        let pca = Pca::fit(&x, 400, 12, 3).unwrap();
        check(&pca, &vars[..3], &dirs);
        let total: f64 = vars.iter().sum();
        assert!((pca.total_variance - total).abs() / total < 0.01);
        // The projections' sample variance is the eigenvalue.
        let p: Vec<f64> = x.chunks_exact(12).map(|r| pca.project(r)[0]).collect();
        let m = p.iter().sum::<f64>() / p.len() as f64;
        let v = p.iter().map(|a| (a - m) * (a - m)).sum::<f64>() / (p.len() - 1) as f64;
        assert!(
            m.abs() < 1e-3 && (v - vars[0]).abs() / vars[0] < 0.01,
            "{m} {v}"
        );
    }

    #[test]
    fn recovers_known_variances_with_more_dimensions_than_samples() {
        // As the action sequences: each sample far longer than the sample count (Gram route).
        let vars = [17.33, 5.22, 1.5];
        let (x, dirs) = exact_samples(60, 500, &vars, 2);
        let pca = Pca::fit(&x, 60, 500, 2).unwrap();
        check(&pca, &vars[..2], &dirs);
        let norm: f64 = pca.components[0].iter().map(|a| a * a).sum();
        assert!((norm - 1.0).abs() < 1e-6, "unit component, |v|^2 = {norm}");
    }

    #[test]
    fn gaussian_samples_within_one_percent() {
        // Random draws: the sample variance of 400k Gaussians is within 0.25% (1 sigma) of
        // the true one, so 1% holds with room; the seed is fixed.
        let (n, d) = (400_000, 4);
        let vars = [9.0, 4.0, 1.0, 0.25];
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let dirs = orthonormal(d, d, &mut rng);
        let mut x = vec![0.0f32; n * d];
        for i in 0..n {
            for (var, v) in vars.iter().zip(&dirs) {
                let z: f64 = StandardNormal.sample(&mut rng);
                for j in 0..d {
                    x[i * d + j] += (z * f64::sqrt(*var) * v[j]) as f32;
                }
            }
        }
        let pca = Pca::fit(&x, n, d, 4).unwrap();
        check(&pca, &vars, &dirs);
    }

    #[test]
    fn subspace_iteration_matches_jacobi_on_a_slowly_decaying_spectrum() {
        // A 120 x 120 matrix Q diag(l) Q^T with eigenvalues 1/(1 + 0.05 i) (each next one only
        // a few percent smaller, so the iteration needs many steps), a near-tie at the top
        // (1 and 0.999) and a zero tail: the leading pairs against a full Jacobi solve.
        let s = 120;
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let q = orthonormal(s, s, &mut rng);
        let lambda: Vec<f64> = (0..s)
            .map(|i| match i {
                0 => 1.0,
                1 => 0.999,
                i if i >= 100 => 0.0,
                i => 1.0 / (1.0 + 0.05 * i as f64),
            })
            .collect();
        let mut m = vec![0.0; s * s];
        for (l, v) in lambda.iter().zip(&q) {
            for i in 0..s {
                for j in 0..s {
                    m[i * s + j] += l * v[i] * v[j];
                }
            }
        }
        let (full, full_vectors) = jacobi_eigen(&mut m.clone(), s);
        for k in [1, 2, 4] {
            let (values, vectors) = leading_eigenpairs(&m, s, k).unwrap();
            for c in 0..k {
                assert!(
                    (values[c] - lambda[c]).abs() < 1e-12 && (full[c] - lambda[c]).abs() < 1e-12,
                    "eigenvalue {c}: subspace {} jacobi {} exact {}",
                    values[c],
                    full[c],
                    lambda[c]
                );
                // The top two are 1e-3 apart: their vectors are still resolved.
                let cos: f64 = (0..s).map(|r| vectors[c][r] * q[c][r]).sum();
                let cos_full: f64 = (0..s).map(|r| full_vectors[r * s + c] * q[c][r]).sum();
                assert!(
                    cos.abs() > 1.0 - 1e-9 && cos_full.abs() > 1.0 - 1e-9,
                    "eigenvector {c}: |cos| {cos} (jacobi {cos_full})"
                );
            }
        }
    }

    #[test]
    fn rejects_degenerate_input() {
        assert!(Pca::fit(&[1.0, 2.0], 1, 2, 1).is_err());
        assert!(Pca::fit(&[1.0, 2.0, 3.0], 2, 2, 1).is_err());
    }
}
