//! Principal component analysis of samples in rows (one row per episode: its flattened
//! action sequence), by faer's self-adjoint eigendecomposition: of the `d x d` sample
//! covariance when `d <= n`, else of the `n x n` Gram matrix, which has the same non-zero
//! eigenvalues (components are then recovered as `X^T u / sqrt((n - 1) lambda)`).
//! Variances are normalised by `n - 1`, as scikit-learn's `explained_variance_`.

use faer::{Mat, Side};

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
        let xc = Mat::<f64>::from_fn(n, d, |i, j| x[i * d + j] as f64 - mean[j]);
        let denom = (n - 1) as f64;
        let total_variance = (0..n)
            .map(|i| (0..d).map(|j| xc[(i, j)] * xc[(i, j)]).sum::<f64>())
            .sum::<f64>()
            / denom;
        let gram = d > n;
        let m = if gram {
            xc.as_ref() * xc.transpose()
        } else {
            xc.transpose() * xc.as_ref()
        };
        let evd = m
            .self_adjoint_eigen(Side::Lower)
            .map_err(|e| format!("PCA: eigendecomposition failed ({e:?})"))?;
        let s = evd.S().column_vector();
        let u = evd.U();
        let size = m.nrows();
        let mut variances = Vec::with_capacity(k);
        let mut components = Vec::with_capacity(k);
        // faer returns eigenvalues in nondecreasing order: the largest are last.
        for c in 0..k {
            let col = size - 1 - c;
            let lambda = s[col].max(0.0);
            let mut v: Vec<f64> = if gram {
                // v = Xc^T u / |Xc^T u|, |Xc^T u| = sqrt(lambda_gram).
                let norm = lambda.sqrt();
                (0..d)
                    .map(|j| {
                        let dot: f64 = (0..n).map(|i| xc[(i, j)] * u[(i, col)]).sum();
                        if norm > 0.0 {
                            dot / norm
                        } else {
                            0.0
                        }
                    })
                    .collect()
            } else {
                (0..d).map(|j| u[(j, col)]).collect()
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
    fn rejects_degenerate_input() {
        assert!(Pca::fit(&[1.0, 2.0], 1, 2, 1).is_err());
        assert!(Pca::fit(&[1.0, 2.0, 3.0], 2, 2, 1).is_err());
    }
}
