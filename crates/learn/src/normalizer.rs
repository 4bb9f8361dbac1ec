//! Running observation normalisation (rsl_rl's `EmpiricalNormalization`): per-entry mean and
//! variance over every observation seen so far, merged batch by batch (Chan et al.'s parallel
//! update), applied as `(x - mean) / (std + eps)`.

/// Running per-entry statistics of a stream of observation vectors.
#[derive(Clone, Debug, PartialEq)]
pub struct Normalizer {
    /// Mean of each entry.
    pub mean: Vec<f64>,
    /// Variance of each entry (population).
    pub var: Vec<f64>,
    /// Vectors seen.
    pub count: f64,
}

/// Added to the std so constant entries do not blow up.
const EPS: f64 = 1e-2;

/// Columns [`Normalizer::update`] and [`Normalizer::apply`] take in one pass over the rows.
const BLOCK: usize = 32;

impl Normalizer {
    /// Statistics of nothing yet: mean 0, variance 1.
    pub fn new(dim: usize) -> Normalizer {
        Normalizer {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 0.0,
        }
    }

    /// Entries per vector.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Merges the `n` vectors in `x` (`[n][dim]`) into the statistics.
    pub fn update(&mut self, x: &[f32], n: usize) {
        let dim = self.dim();
        if n == 0 {
            return;
        }
        let (na, nb) = (self.count, n as f64);
        let total = na + nb;
        // By blocks of columns, each summed in row order: a pass down one column at a time
        // strode across the rows and waited on every add (2.5 ms of a 4096-env step).
        for c0 in (0..dim).step_by(BLOCK) {
            let w = BLOCK.min(dim - c0);
            let rows = || x[..n * dim].chunks_exact(dim).map(|row| &row[c0..c0 + w]);
            let mut m = [0.0f64; BLOCK];
            for row in rows() {
                m.iter_mut().zip(row).for_each(|(m, &x)| *m += x as f64);
            }
            m.iter_mut().for_each(|m| *m /= nb);
            let mut v = [0.0f64; BLOCK];
            for row in rows() {
                let cols = v.iter_mut().zip(row).zip(&m);
                cols.for_each(|((v, &x), m)| *v += (x as f64 - m) * (x as f64 - m));
            }
            for k in 0..w {
                let (j, v) = (c0 + k, v[k] / nb);
                let delta = m[k] - self.mean[j];
                let prior_var = if na > 0.0 { self.var[j] } else { 0.0 };
                self.mean[j] += delta * nb / total;
                self.var[j] = (prior_var * na + v * nb + delta * delta * na * nb / total) / total;
            }
        }
        self.count = total;
    }

    /// Normalises the `n` vectors of `x` into `out`.
    pub fn apply(&self, x: &[f32], n: usize, out: &mut [f32]) {
        let dim = self.dim();
        for c0 in (0..dim).step_by(BLOCK) {
            let w = BLOCK.min(dim - c0);
            let mut s = [1.0f64; BLOCK];
            s.iter_mut()
                .zip(&self.var[c0..c0 + w])
                .for_each(|(s, v)| *s = v.sqrt() + EPS);
            let mean = &self.mean[c0..c0 + w];
            let rows = x[..n * dim]
                .chunks_exact(dim)
                .zip(out.chunks_exact_mut(dim));
            for (xr, or) in rows {
                let cols = or[c0..c0 + w].iter_mut().zip(&xr[c0..c0 + w]);
                cols.zip(mean.iter().zip(&s))
                    .for_each(|((o, &x), (m, s))| *o = ((x as f64 - m) / s) as f32);
            }
        }
    }

    /// Entry `j` of one vector, normalised.
    pub fn normalize(&self, j: usize, x: f64) -> f64 {
        (x - self.mean[j]) / (self.var[j].sqrt() + EPS)
    }

    /// Inverse of [`Normalizer::normalize`].
    pub fn denormalize(&self, j: usize, y: f64) -> f64 {
        y * (self.var[j].sqrt() + EPS) + self.mean[j]
    }

    /// Statistics that apply the affine map `(mean, inv_std)` of [`Normalizer::affine`] (a
    /// saved policy's), weighted as `count` vectors seen against those merged later.
    pub fn from_affine(mean: &[f32], inv_std: &[f32], count: f64) -> Normalizer {
        let var = inv_std
            .iter()
            .map(|&inv| (1.0 / inv as f64 - EPS).max(0.0).powi(2))
            .collect();
        Normalizer {
            mean: mean.iter().map(|&m| m as f64).collect(),
            var,
            count,
        }
    }

    /// The affine map as f32 `(mean, 1 / (std + eps))`, for exporting.
    pub fn affine(&self) -> (Vec<f32>, Vec<f32>) {
        let mean = self.mean.iter().map(|m| *m as f32).collect();
        let inv = self
            .var
            .iter()
            .map(|v| (1.0 / (v.sqrt() + EPS)) as f32)
            .collect();
        (mean, inv)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batched_updates_equal_the_statistics_of_all_samples() {
        // 3 batches of a 2-entry stream; compare with a one-shot mean/variance.
        let data: Vec<f32> = (0..60)
            .map(|i| ((i * 37) % 11) as f32 * 0.5 - 1.0)
            .collect();
        let mut norm = Normalizer::new(2);
        norm.update(&data[..20], 10);
        norm.update(&data[20..34], 7);
        norm.update(&data[34..], 13);
        assert_eq!(norm.count, 30.0);
        for j in 0..2 {
            let xs: Vec<f64> = (0..30).map(|r| data[r * 2 + j] as f64).collect();
            let m = xs.iter().sum::<f64>() / 30.0;
            let v = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / 30.0;
            assert!((norm.mean[j] - m).abs() < 1e-12, "{} vs {m}", norm.mean[j]);
            assert!((norm.var[j] - v).abs() < 1e-12, "{} vs {v}", norm.var[j]);
        }
        let mut out = vec![0.0f32; 60];
        norm.apply(&data, 30, &mut out);
        let m0: f32 = (0..30).map(|r| out[r * 2]).sum::<f32>() / 30.0;
        assert!(m0.abs() < 1e-5, "normalised mean {m0}");

        // Rebuilt from its exported map, it normalises the same way.
        let (mean, inv) = norm.affine();
        let back = Normalizer::from_affine(&mean, &inv, norm.count);
        let mut again = vec![0.0f32; 60];
        back.apply(&data, 30, &mut again);
        for (a, b) in again.iter().zip(&out) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
        assert_eq!(back.count, 30.0);
    }
}
