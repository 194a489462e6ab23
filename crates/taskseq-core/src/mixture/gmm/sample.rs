//! Drawing samples from a fitted mixture (scikit-learn's `GaussianMixture.sample`).

use super::*;

impl Gmm {
    /// Draws `n` samples: counts per component from a multinomial over the weights, then each
    /// component's samples in order (as scikit-learn does). Returns the samples (n x D) and labels.
    pub fn sample<R: Rng + ?Sized>(
        &self,
        n: usize,
        rng: &mut R,
    ) -> Result<(DMatrix<f64>, Vec<usize>)> {
        self.sample_cancellable(n, rng, &crate::cancel::CancelToken::default())
    }

    /// [`Gmm::sample`] that stops with [`Error::Cancelled`] once `cancel`
    /// is raised; the samples drawn are the same.
    pub fn sample_cancellable<R: Rng + ?Sized>(
        &self,
        n: usize,
        rng: &mut R,
        cancel: &crate::cancel::CancelToken,
    ) -> Result<(DMatrix<f64>, Vec<usize>)> {
        let (rows, labels) = self.sample_rows_cancellable(n, rng, cancel)?;
        Ok((DMatrix::from_row_slice(n, self.dim(), &rows), labels))
    }

    /// [`Gmm::sample_cancellable`] with the samples row-major in one `Vec` (n * D), written once
    /// (no zero-filled matrix first: a numpy array can take the buffer as it is). `cancel` is
    /// checked about every million floating-point operations, i.e. every few milliseconds.
    pub fn sample_rows_cancellable<R: Rng + ?Sized>(
        &self,
        n: usize,
        rng: &mut R,
        cancel: &crate::cancel::CancelToken,
    ) -> Result<(Vec<f64>, Vec<usize>)> {
        let h = self.n_components();
        let d = self.dim();
        let mut counts = vec![0usize; h];
        for i in 0..n {
            if i % (1 << 16) == 0 {
                cancel.check()?;
            }
            let u: f64 = rng.random();
            let mut acc = 0.0;
            let mut pick = h - 1;
            for k in 0..h {
                acc += self.weights[k];
                if u < acc {
                    pick = k;
                    break;
                }
            }
            counts[pick] += 1;
        }
        let check_every = ((1usize << 20) / (d * d + d).max(1)).max(1);
        let mut out = Vec::new();
        out.try_reserve_exact(n.saturating_mul(d))
            .map_err(|_| Error::InvalidInput {
                what: "n_samples".into(),
                message: format!("{n} samples of dimension {d} do not fit in memory"),
            })?;
        let mut labels = Vec::with_capacity(n);
        let mut row = 0;
        let mut z = DVector::zeros(d);
        let mut lz = DVector::zeros(d);
        for k in 0..h {
            cancel.check()?;
            let l = cholesky_lower(&self.covariances[k], &format!("component {k}"))
                .map_err(|e| e.at_component(k))?;
            for _ in 0..counts[k] {
                if row % check_every == 0 {
                    cancel.check()?;
                }
                for v in z.iter_mut() {
                    *v = StandardNormal.sample(rng);
                }
                // mean + L z, summed in the order `mean + &l * &z` sums (same bits as before).
                lz.gemv(1.0, &l, &z, 0.0);
                out.extend((0..d).map(|i| self.means[(k, i)] + lz[i]));
                labels.push(k);
                row += 1;
            }
        }
        Ok((out, labels))
    }
}
