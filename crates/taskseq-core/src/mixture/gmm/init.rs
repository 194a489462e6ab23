//! Where EM starts (scikit-learn's `_initialize`, plus the `time` bins of docs/METHOD.md 2.1):
//! initial responsibilities by k-means, random, random-from-data or time bins, turned into the
//! first parameters, overridden by the given `*_init`.

use super::*;

/// Initial responsibilities (n x H, row-major) for the configured method.
pub(crate) fn initial_resp(data: &Data, config: &GmmConfig, rng: &mut StdRng) -> Result<Vec<f64>> {
    let (n, d, h) = (data.n, data.d, config.n_components);
    let mut resp = vec![0.0; n * h];
    match config.init {
        InitMethod::KMeans => {
            let stop = || config.cancel.is_cancelled();
            let labels = kmeans::kmeans_labels(&data.x, (n, d, h), rng, &stop);
            config.cancel.check()?;
            for (i, &l) in labels.iter().enumerate() {
                resp[i * h + l] = 1.0;
            }
        }
        InitMethod::KMeansPlusPlus => {
            for (k, i) in kmeans::plusplus_indices(&data.x, n, d, h, rng)
                .into_iter()
                .enumerate()
            {
                resp[i * h + k] = 1.0;
            }
        }
        InitMethod::Random => {
            for i in 0..n {
                let r = &mut resp[i * h..(i + 1) * h];
                r.iter_mut().for_each(|v| *v = rng.random::<f64>());
                let s: f64 = r.iter().sum();
                r.iter_mut().for_each(|v| *v /= s);
            }
        }
        InitMethod::RandomFromData => {
            let idx = rand::seq::index::sample(rng, n, h);
            for (k, i) in idx.into_iter().enumerate() {
                resp[i * h + k] = 1.0;
            }
        }
        InitMethod::Time => {
            let (lo, hi) = (0..n).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), i| {
                let t = data.x[i * d];
                (lo.min(t), hi.max(t))
            });
            if !(hi > lo) {
                return Err(Error::Data(format!(
                    "time init: the time column (column 0) is constant ({lo}); use init kmeans or give varying times"
                )));
            }
            let mut counts = vec![0usize; h];
            for i in 0..n {
                let t = data.x[i * d];
                let b = (((t - lo) / (hi - lo) * h as f64).floor() as usize).min(h - 1);
                resp[i * h + b] = 1.0;
                counts[b] += 1;
            }
            if let Some(b) = counts.iter().position(|&c| c < 2) {
                return Err(Error::Data(format!(
                    "time init: time bin {b} of {h} holds {} samples; use fewer components or init kmeans",
                    counts[b]
                )));
            }
        }
    }
    Ok(resp)
}

/// scikit-learn's `_initialize`: parameters from initial responsibilities, overridden by `*_init`.
pub(super) fn initialize(data: &Data, config: &GmmConfig, rng: &mut StdRng) -> Result<Gmm> {
    let h = config.n_components;
    let all_given = config.weights_init.is_some()
        && config.means_init.is_some()
        && config.precisions_init.is_some();
    let (mut weights, mut means, mut covs) = if all_given {
        (
            DVector::zeros(h),
            DMatrix::zeros(h, data.d),
            vec![DMatrix::zeros(data.d, data.d); h],
        )
    } else {
        let resp = initial_resp(data, config, rng)?;
        let mut w = DMatrix::zeros(data.n, data.d);
        let (nk, m, c) = estimate_parameters(data, &resp, h, config.reg_covar, &mut w);
        (nk / data.n as f64, m, c)
    };
    if let Some(w) = &config.weights_init {
        weights = w.clone();
    }
    if let Some(m) = &config.means_init {
        means = m.clone();
    }
    let mut precisions_chol = Vec::with_capacity(h);
    let mut log_det = Vec::with_capacity(h);
    if let Some(precs) = &config.precisions_init {
        for (k, p) in precs.iter().enumerate() {
            let (pc, ld) = precision_cholesky_from_precision(p, k)?;
            precisions_chol.push(pc);
            log_det.push(ld);
        }
        covs = precs
            .iter()
            .map(|p| {
                p.clone()
                    .try_inverse()
                    .unwrap_or_else(|| DMatrix::zeros(data.d, data.d))
            })
            .collect();
    } else {
        for (k, c) in covs.iter().enumerate() {
            let (p, ld) = precision_cholesky(c, k, || {
                format!("GMM component {k} of {h} (initialization)")
            })?;
            precisions_chol.push(p);
            log_det.push(ld);
        }
    }
    Ok(Gmm {
        weights,
        means,
        covariances: covs,
        precisions_chol,
        log_det_prec_chol: log_det,
        fit: EmReport::unfitted(),
    })
}
