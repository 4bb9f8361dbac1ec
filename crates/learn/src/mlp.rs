//! A multilayer perceptron written out by hand: forward, backward and its parameters in one
//! flat `f32` vector, matrix products on the `gemm` crate. Scratch buffers live in an
//! [`MlpCache`] sized once for the largest batch, so no minibatch allocates.

use std::cell::Cell;

use gemm::{gemm, Parallelism};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Hidden-layer activation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// `x` for `x > 0`, else `e^x - 1`.
    Elu,
    /// `max(x, 0)`.
    Relu,
    /// `tanh(x)`.
    Tanh,
}

impl Activation {
    #[inline]
    fn apply(self, x: f32) -> f32 {
        match self {
            Activation::Elu => {
                let e = expm1_nonpositive(x.min(0.0));
                if x > 0.0 {
                    x
                } else {
                    e
                }
            }
            Activation::Relu => x.max(0.0),
            Activation::Tanh => x.tanh(),
        }
    }

    /// `y = act(y)` element-wise, in place (one loop per kind, so each vectorises).
    fn apply_in_place(self, y: &mut [f32]) {
        match self {
            Activation::Elu => y.iter_mut().for_each(|y| *y = Activation::Elu.apply(*y)),
            Activation::Relu => y.iter_mut().for_each(|y| *y = y.max(0.0)),
            Activation::Tanh => y.iter_mut().for_each(|y| *y = y.tanh()),
        }
    }

    /// `d *= act'(z)` element-wise, from `y = act(z)` alone: all three derivatives are
    /// functions of the output (ELU: `y + 1` where `y <= 0`; `z > 0` exactly where `y > 0`),
    /// so the forward pass keeps no pre-activations.
    fn grad_slice(self, y: &[f32], d: &mut [f32]) {
        match self {
            Activation::Elu => d
                .iter_mut()
                .zip(y)
                .for_each(|(d, y)| *d *= if *y > 0.0 { 1.0 } else { y + 1.0 }),
            Activation::Relu => d
                .iter_mut()
                .zip(y)
                .for_each(|(d, y)| *d *= if *y > 0.0 { 1.0 } else { 0.0 }),
            Activation::Tanh => d.iter_mut().zip(y).for_each(|(d, y)| *d *= 1.0 - y * y),
        }
    }
}

/// `e^x - 1` for `x <= 0` (Cephes' `expf` reduction and polynomial, relative error about
/// 1e-7), branch-free so the activation loops vectorise; libm's `expm1f` is a call per
/// element and took a tenth of a training iteration.
#[inline(always)]
fn expm1_nonpositive(x: f32) -> f32 {
    let x = x.max(-87.0);
    let n = (x * std::f32::consts::LOG2_E + 0.5).floor();
    // x - n ln 2 in two parts, so the reduced argument stays exact.
    let r = x - n * 0.693_359_4 + n * 2.121_944_4e-4;
    let z = r * r;
    let p = ((((1.987_569_1e-4 * r + 1.398_2e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 0.166_666_65)
        * r
        + 0.5;
    // e^x - 1 = 2^n (r + z p) + (2^n - 1): exact cancellation-free at n = 0. 2^n from the
    // bits of `n + 1.5 * 2^23`, whose low mantissa bits hold the integer `n` (-126..=0):
    // `n as i32` would saturate and test for NaN per element, which keeps the loop scalar.
    let n_bits = (n + 12_582_912.0).to_bits().wrapping_sub(0x4B40_0000);
    let two_n = f32::from_bits(n_bits.wrapping_add(127) << 23);
    (r + z * p) * two_n + (two_n - 1.0)
}

/// The element types [`matmul`] runs on.
pub trait Real: Copy + 'static {
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
}

impl Real for f32 {
    const ZERO: f32 = 0.0;
    const ONE: f32 = 1.0;
}

impl Real for f64 {
    const ZERO: f64 = 0.0;
    const ONE: f64 = 1.0;
}

thread_local! {
    /// Set while this thread runs a pass beside another one (see [`serial`]).
    static SERIAL: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` with every product and element-wise pass of this module on the calling thread
/// alone. Two networks' passes run side by side (`rayon::join`), one per core, keep both
/// cores busier than each pass split over both: a 128-wide layer's products split poorly.
/// The results are the same bits either way (no reduction is split between threads).
pub fn serial<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            SERIAL.set(self.0);
        }
    }
    let _restore = Restore(SERIAL.replace(true));
    f()
}

/// Whether this module's work may split over the thread pool here.
fn parallel() -> bool {
    !SERIAL.get() && rayon::current_num_threads() > 1
}

/// `dst[m x n] (+)= lhs[m x k] * rhs[k x n]`, `dst` row-major, the operands with the given
/// (row, column) strides (a transpose is a swap of the two). Panics if the strides address
/// an element outside a slice.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn matmul<T: Real>(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [T],
    accumulate: bool,
    lhs: &[T],
    (lhs_rs, lhs_cs): (isize, isize),
    rhs: &[T],
    (rhs_rs, rhs_cs): (isize, isize),
) {
    if m == 0 || n == 0 {
        return;
    }
    // The last element each operand's strides reach.
    let last = |rows: usize, cols: usize, rs: isize, cs: isize| {
        assert!(rs >= 0 && cs >= 0, "negative strides");
        (rows - 1) * rs as usize + (cols - 1) * cs as usize
    };
    assert!(dst.len() >= m * n, "dst holds {} of {m} x {n}", dst.len());
    assert!(
        k == 0 || last(m, k, lhs_rs, lhs_cs) < lhs.len(),
        "lhs too short"
    );
    assert!(
        k == 0 || last(k, n, rhs_rs, rhs_cs) < rhs.len(),
        "rhs too short"
    );
    let par = if parallel() && m * n * k > 1 << 16 {
        Parallelism::Rayon(rayon::current_num_threads())
    } else {
        Parallelism::None
    };
    // SAFETY: the asserts keep every element the strides address inside its slice, and
    // `dst`, borrowed mutably, aliases neither operand.
    unsafe {
        gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            lhs.as_ptr(),
            lhs_cs,
            lhs_rs,
            rhs.as_ptr(),
            rhs_cs,
            rhs_rs,
            if accumulate { T::ONE } else { T::ZERO },
            T::ONE,
            false,
            false,
            false,
            par,
        );
    }
}

/// Element-wise passes over at least this many entries run on the thread pool.
const PAR_ELEMENTS: usize = 1 << 15;

/// Rows a pass takes through every layer before the next rows: 256 rows of a 128-wide layer
/// are 128 KiB, so a block's inputs, outputs and gradients stay in a core's L2 cache. A
/// training minibatch (24,576 rows) went through whole, each layer's output written out to
/// memory and read back by the activation and the next product: forward and backward of
/// both Go2-W networks took 76.2 ms; by blocks of 128-512 rows, 55-60 ms.
pub const CHUNK_ROWS: usize = 256;

/// Rows per task of the parallel element-wise passes (a task per 128-wide row costs more
/// to schedule than the row takes).
const ROWS_PER_TASK: usize = 64;

/// An MLP `sizes[0] -> ... -> sizes[L]`, linear output layer.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    /// Layer widths, input first.
    pub sizes: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Parameters: for each layer, weights `[in][out]` then biases `[out]`.
    pub params: Vec<f32>,
}

/// Per-batch scratch of an [`Mlp`]: the outputs of every layer.
#[derive(Clone, Debug)]
pub struct MlpCache {
    batch: usize,
    /// Outputs per layer `[batch][out]` (the last is the network's output).
    y: Vec<Vec<f32>>,
    /// Gradient scratch, two buffers of the widest layer for a block of rows (the backward
    /// pass goes by blocks of [`CHUNK_ROWS`]).
    g: [Vec<f32>; 2],
}

impl Mlp {
    /// A network with orthogonal-like scaled Gaussian weights (std `gain / sqrt(in)`) and
    /// zero biases; the last layer uses `out_gain`.
    pub fn new(sizes: &[usize], activation: Activation, out_gain: f32, rng: &mut impl Rng) -> Mlp {
        let mut params = Vec::new();
        for l in 0..sizes.len() - 1 {
            let (i, o) = (sizes[l], sizes[l + 1]);
            let gain = if l + 2 == sizes.len() {
                out_gain
            } else {
                2f32.sqrt()
            };
            let std = gain / (i as f32).sqrt();
            for _ in 0..i * o {
                let x: f32 = StandardNormal.sample(rng);
                params.push(x * std);
            }
            params.extend(std::iter::repeat_n(0.0, o));
        }
        Mlp {
            sizes: sizes.to_vec(),
            activation,
            params,
        }
    }

    /// Number of layers (weight matrices).
    pub fn layers(&self) -> usize {
        self.sizes.len() - 1
    }

    /// Offset of layer `l`'s weights in `params` (biases follow them).
    pub fn offset(&self, l: usize) -> usize {
        (0..l)
            .map(|k| self.sizes[k] * self.sizes[k + 1] + self.sizes[k + 1])
            .sum()
    }

    /// Input and output widths.
    pub fn io(&self) -> (usize, usize) {
        (self.sizes[0], *self.sizes.last().unwrap())
    }

    /// Scratch for batches of up to `batch` rows.
    pub fn cache(&self, batch: usize) -> MlpCache {
        let widest = *self.sizes.iter().max().unwrap();
        MlpCache {
            batch,
            y: (1..self.sizes.len())
                .map(|l| vec![0.0; batch * self.sizes[l]])
                .collect(),
            g: [0, 1].map(|_| vec![0.0; batch.min(CHUNK_ROWS) * widest]),
        }
    }

    /// Forward pass of `batch` rows of `x` (`[batch][in]`); the output is
    /// `cache.output(batch)`.
    pub fn forward(&self, x: &[f32], batch: usize, cache: &mut MlpCache) {
        assert!(
            batch <= cache.batch,
            "batch {batch} larger than the cache's {}",
            cache.batch
        );
        assert_eq!(x.len(), batch * self.sizes[0], "input: wrong length");
        let last = self.layers() - 1;
        // A block of rows through every layer, then the next: each layer's output is still
        // in the core's cache when the activation and the next product read it. A product
        // split over the pool gets a block per thread (a row's output does not depend on the
        // block it is computed in).
        let block = if parallel() {
            CHUNK_ROWS * rayon::current_num_threads()
        } else {
            CHUNK_ROWS
        };
        for r0 in (0..batch).step_by(block) {
            let rows = block.min(batch - r0);
            for l in 0..self.layers() {
                let (i, o) = (self.sizes[l], self.sizes[l + 1]);
                let off = self.offset(l);
                let w = &self.params[off..off + i * o];
                let b = &self.params[off + i * o..off + i * o + o];
                let (prev, rest) = cache.y.split_at_mut(l);
                let input: &[f32] = if l == 0 { x } else { &prev[l - 1] };
                let input = &input[r0 * i..(r0 + rows) * i];
                let y = &mut rest[0][r0 * o..(r0 + rows) * o];
                matmul(
                    rows,
                    o,
                    i,
                    y,
                    false,
                    input,
                    (i as isize, 1),
                    w,
                    (o as isize, 1),
                );
                let act = self.activation;
                let bias_act = |yr: &mut [f32]| {
                    yr.iter_mut().zip(b).for_each(|(y, b)| *y += b);
                    if l != last {
                        act.apply_in_place(yr);
                    }
                };
                // Element-wise, so the split over threads cannot change a bit.
                if parallel() && rows * o >= PAR_ELEMENTS {
                    y.par_chunks_mut(ROWS_PER_TASK * o)
                        .for_each(|c| c.chunks_mut(o).for_each(bias_act));
                } else {
                    y.chunks_mut(o).for_each(bias_act);
                }
            }
        }
    }

    /// The output of the last forward pass, `[batch][out]`.
    pub fn output<'a>(&self, cache: &'a MlpCache, batch: usize) -> &'a [f32] {
        &cache.y[self.layers() - 1][..batch * self.io().1]
    }

    /// The last hidden layer's output of the last forward pass, `[batch][width]` (the
    /// features the output layer reads). Panics for a network without hidden layers.
    pub fn features<'a>(&self, cache: &'a MlpCache, batch: usize) -> &'a [f32] {
        let l = self.layers();
        assert!(l >= 2, "a network without hidden layers has no features");
        &cache.y[l - 2][..batch * self.sizes[l - 1]]
    }

    /// Backward pass after [`Mlp::forward`] on the same `x`: adds `d loss / d params` to
    /// `grad` given `d loss / d output` (`[batch][out]`).
    pub fn backward(
        &self,
        x: &[f32],
        batch: usize,
        cache: &mut MlpCache,
        d_out: &[f32],
        grad: &mut [f32],
    ) {
        assert_eq!(grad.len(), self.params.len());
        let n = self.layers();
        let out = self.io().1;
        let MlpCache { y, g, .. } = cache;
        let [ga, gb] = g;
        // By blocks of rows, as in `forward`; the weights' gradients add up block by block.
        for r0 in (0..batch).step_by(CHUNK_ROWS) {
            let rows = CHUNK_ROWS.min(batch - r0);
            ga[..rows * out].copy_from_slice(&d_out[r0 * out..(r0 + rows) * out]);
            for l in (0..n).rev() {
                let (i, o) = (self.sizes[l], self.sizes[l + 1]);
                // dz = dy * act'(z) on hidden layers (the output layer is linear).
                let dz = &mut ga[..rows * o];
                if l != n - 1 {
                    let yl = &y[l][r0 * o..(r0 + rows) * o];
                    let act = self.activation;
                    if parallel() && rows * o >= PAR_ELEMENTS {
                        let chunk = ROWS_PER_TASK * o;
                        dz.par_chunks_mut(chunk)
                            .zip(yl.par_chunks(chunk))
                            .for_each(|(d, yr)| act.grad_slice(yr, d));
                    } else {
                        act.grad_slice(yl, dz);
                    }
                }
                let off = self.offset(l);
                let input: &[f32] = if l == 0 { x } else { &y[l - 1] };
                let input = &input[r0 * i..(r0 + rows) * i];
                // dW += input^T dz ; db += sum over the rows of dz.
                let (gw, gbias) = grad[off..off + i * o + o].split_at_mut(i * o);
                matmul(
                    i,
                    o,
                    rows,
                    gw,
                    true,
                    input,
                    (1, i as isize),
                    dz,
                    (o as isize, 1),
                );
                sum_rows(dz, o, gbias);
                if l > 0 {
                    // d input = dz W^T.
                    let w = &self.params[off..off + i * o];
                    let dx = &mut gb[..rows * i];
                    matmul(
                        rows,
                        i,
                        o,
                        dx,
                        false,
                        dz,
                        (o as isize, 1),
                        w,
                        (1, o as isize),
                    );
                    std::mem::swap(ga, gb);
                }
            }
        }
    }
}

/// `acc[c] += sum_r m[r][c]` over the rows of a row-major `[rows][cols]` matrix, each
/// column summed in row order (so the result does not depend on the thread count); the
/// columns split over the thread pool in blocks of 16.
fn sum_rows(m: &[f32], cols: usize, acc: &mut [f32]) {
    const BLOCK: usize = 16;
    let block = |(b, acc): (usize, &mut [f32])| {
        let (c0, w) = (b * BLOCK, acc.len());
        for row in m.chunks_exact(cols) {
            acc.iter_mut()
                .zip(&row[c0..c0 + w])
                .for_each(|(a, v)| *a += v);
        }
    };
    if parallel() && m.len() >= PAR_ELEMENTS && cols > BLOCK {
        acc.par_chunks_mut(BLOCK).enumerate().for_each(block);
    } else {
        // One block of every column: one pass over the rows.
        block((0, acc));
    }
}

impl MlpCache {
    /// Largest batch this cache holds.
    pub fn capacity(&self) -> usize {
        self.batch
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_expm1_matches_libm() {
        let mut worst: f32 = 0.0;
        for i in 0..=200_000 {
            let x = -30.0 * (i as f32 / 200_000.0).powi(3);
            let (got, want) = (expm1_nonpositive(x), x.exp_m1());
            worst = worst.max((got - want).abs() / want.abs().max(1e-30));
        }
        assert!(worst < 1e-6, "relative error {worst}");
        assert_eq!(expm1_nonpositive(0.0), 0.0);
        assert_eq!(expm1_nonpositive(-200.0), -1.0);
    }
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// `n` numbers drawn uniformly from [-1, 1).
    fn uniform(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    /// Loss = sum of w_k * output_k, with fixed random w: its gradient is exact to compare.
    fn loss(net: &Mlp, x: &[f32], batch: usize, w: &[f32]) -> f64 {
        let mut cache = net.cache(batch);
        net.forward(x, batch, &mut cache);
        net.output(&cache, batch)
            .iter()
            .zip(w)
            .map(|(a, b)| (*a as f64) * (*b as f64))
            .sum()
    }

    /// One forward and backward pass of a training-sized network on a 2-thread pool, split
    /// over the pool or (`alone`) on one thread: the output and the gradient's bits.
    fn pass_bits(alone: bool) -> (Vec<u32>, Vec<u32>) {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        pool.install(|| {
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let net = Mlp::new(&[70, 128, 128, 16], Activation::Elu, 1.0, &mut rng);
            let batch = 3000;
            let x = uniform(&mut rng, batch * 70);
            let d = uniform(&mut rng, batch * 16);
            let mut cache = net.cache(batch);
            let mut grad = vec![0.0; net.params.len()];
            let mut pass = || {
                assert_eq!(parallel(), !alone);
                net.forward(&x, batch, &mut cache);
                net.backward(&x, batch, &mut cache, &d, &mut grad);
            };
            if alone {
                serial(pass)
            } else {
                pass()
            }
            assert!(parallel(), "serial left its flag set");
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            (bits(net.output(&cache, batch)), bits(&grad))
        })
    }

    #[test]
    fn a_pass_on_one_thread_gives_the_bits_of_a_pass_split_over_two() {
        assert!(pass_bits(true) == pass_bits(false));
    }

    #[test]
    fn a_batch_of_many_blocks_has_the_summed_gradient_of_its_rows() {
        // Blocks of `CHUNK_ROWS` rows, the last one partial: the batch's gradient is the sum
        // of each row's gradient alone, and so is its output row by row.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let net = Mlp::new(&[9, 16, 12, 3], Activation::Elu, 1.0, &mut rng);
        let batch = 2 * CHUNK_ROWS + 37;
        let x = uniform(&mut rng, batch * 9);
        let d = uniform(&mut rng, batch * 3);
        let mut cache = net.cache(batch);
        let mut grad = vec![0.0; net.params.len()];
        net.forward(&x, batch, &mut cache);
        net.backward(&x, batch, &mut cache, &d, &mut grad);
        let out = net.output(&cache, batch).to_vec();
        let (mut sum, mut one) = (vec![0.0f64; grad.len()], net.cache(1));
        for r in 0..batch {
            let mut g = vec![0.0; grad.len()];
            net.forward(&x[r * 9..(r + 1) * 9], 1, &mut one);
            assert_eq!(net.output(&one, 1), &out[r * 3..(r + 1) * 3], "row {r}");
            net.backward(
                &x[r * 9..(r + 1) * 9],
                1,
                &mut one,
                &d[r * 3..(r + 1) * 3],
                &mut g,
            );
            sum.iter_mut().zip(&g).for_each(|(s, g)| *s += *g as f64);
        }
        let scale = sum.iter().fold(0.0f64, |m, s| m.max(s.abs()));
        for (p, (g, s)) in grad.iter().zip(&sum).enumerate() {
            assert!(
                (*g as f64 - s).abs() < 1e-4 * scale,
                "parameter {p}: {g} against the rows' sum {s}"
            );
        }
    }

    #[test]
    fn backward_matches_finite_differences() {
        for act in [Activation::Elu, Activation::Tanh, Activation::Relu] {
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let mut net = Mlp::new(&[5, 7, 6, 3], act, 1.0, &mut rng);
            let batch = 4;
            let x = uniform(&mut rng, batch * 5);
            let w = uniform(&mut rng, batch * 3);
            let mut cache = net.cache(batch);
            net.forward(&x, batch, &mut cache);
            let mut grad = vec![0.0; net.params.len()];
            net.backward(&x, batch, &mut cache, &w, &mut grad);
            let eps = 1e-2f32;
            let mut worst: f64 = 0.0;
            for p in 0..net.params.len() {
                let orig = net.params[p];
                net.params[p] = orig + eps;
                let up = loss(&net, &x, batch, &w);
                net.params[p] = orig - eps;
                let down = loss(&net, &x, batch, &w);
                net.params[p] = orig;
                let fd = (up - down) / (2.0 * eps as f64);
                let err =
                    (fd - grad[p] as f64).abs() / (fd.abs().max(grad[p].abs() as f64).max(1e-2));
                worst = worst.max(err);
            }
            // ReLU's kink can sit inside the difference interval for a parameter or two.
            let bound = if act == Activation::Relu { 5e-2 } else { 1e-2 };
            assert!(
                worst < bound,
                "{act:?}: worst relative gradient error {worst}"
            );
        }
    }
}
