//! The checks every mixture's fit shares: EM settings, data, given parameters and initial values;
//! errors name the setting or the array and the value.

use super::*;

pub(super) fn validate_data(x: &DMatrix<f64>, h: usize) -> Result<()> {
    let (n, d) = x.shape();
    if d == 0 {
        return Err(Error::invalid("X", "data have no columns"));
    }
    check_finite("X", x.as_slice())?;
    if n < h {
        return Err(Error::Data(format!(
            "{n} samples is fewer than the {h} components requested; use fewer components or more data"
        )));
    }
    if n < 2 {
        return Err(Error::Data("EM needs at least 2 samples".into()));
    }
    Ok(())
}

/// Checks a mixture's parameters (shapes, finite values, weights non-negative summing to 1 within
/// 1e-6) before they are used; positive definiteness is left to the factorizations.
/// Checks the EM settings every model shares (components, regularization, tolerance, iterations).
/// Refuses the Euclidean `weights_init`, `means_init` and `precisions_init` for a model that has
/// no use for them (`what`: "pose models", ...).
pub(crate) fn refuse_euclidean_inits(config: &GmmConfig, what: &str) -> Result<()> {
    if config.weights_init.is_some()
        || config.means_init.is_some()
        || config.precisions_init.is_some()
    {
        return Err(Error::invalid(
            "init",
            format!(
                "weights_init, means_init and precisions_init are not supported by {what}; choose an init method"
            ),
        ));
    }
    Ok(())
}

pub(crate) fn check_settings(config: &GmmConfig) -> Result<()> {
    let h = config.n_components;
    if h == 0 {
        return Err(Error::invalid("n_components", "must be at least 1"));
    }
    if !(config.reg_covar >= 0.0) || !config.reg_covar.is_finite() {
        return Err(Error::invalid(
            "reg_covar",
            format!("must be finite and >= 0, got {}", config.reg_covar),
        ));
    }
    if !(config.tol >= 0.0) {
        return Err(Error::invalid(
            "tol",
            format!("must be >= 0, got {}", config.tol),
        ));
    }
    if config.max_iter == 0 {
        return Err(Error::invalid("max_iter", "must be at least 1"));
    }
    if config.n_init == 0 {
        return Err(Error::invalid("n_init", "must be at least 1"));
    }
    Ok(())
}

pub(crate) fn validate_params(
    weights: &[f64],
    means: &DMatrix<f64>,
    covariances: &[DMatrix<f64>],
) -> Result<()> {
    let h = weights.len();
    if h == 0 {
        return Err(Error::invalid(
            "weights",
            "a mixture needs at least one component",
        ));
    }
    let d = means.ncols();
    if means.nrows() != h || d == 0 {
        return Err(Error::invalid(
            "means",
            format!("expected shape ({h}, D), got {:?}", means.shape()),
        ));
    }
    if covariances.len() != h || covariances.iter().any(|c| c.shape() != (d, d)) {
        return Err(Error::invalid(
            "covariances",
            format!("expected {h} matrices of shape ({d}, {d})"),
        ));
    }
    check_finite("weights", weights)?;
    check_finite("means", means.as_slice())?;
    for (k, c) in covariances.iter().enumerate() {
        check_finite("covariances", c.as_slice())?;
        check_symmetric(&format!("covariances[{k}]"), c)?;
    }
    let sum: f64 = weights.iter().sum();
    if weights.iter().any(|&w| w < 0.0) || (sum - 1.0).abs() > 1e-6 {
        return Err(Error::invalid(
            "weights",
            format!("must be non-negative and sum to 1 (sum is {sum})"),
        ));
    }
    Ok(())
}

pub(super) fn validate_inits(config: &GmmConfig, d: usize) -> Result<()> {
    let h = config.n_components;
    if let Some(w) = &config.weights_init {
        if w.len() != h {
            return Err(Error::invalid(
                "weights_init",
                format!("expected length {h}, got {}", w.len()),
            ));
        }
        check_finite("weights_init", w.as_slice())?;
        if w.iter().any(|&v| v < 0.0) || (w.sum() - 1.0).abs() > 1e-6 {
            return Err(Error::invalid(
                "weights_init",
                format!("must be non-negative and sum to 1 (sum is {})", w.sum()),
            ));
        }
    }
    if let Some(m) = &config.means_init {
        if m.shape() != (h, d) {
            return Err(Error::invalid(
                "means_init",
                format!("expected shape ({h}, {d}), got {:?}", m.shape()),
            ));
        }
        check_finite("means_init", m.as_slice())?;
    }
    if let Some(p) = &config.precisions_init {
        if p.len() != h || p.iter().any(|m| m.shape() != (d, d)) {
            return Err(Error::invalid(
                "precisions_init",
                format!("expected {h} matrices of shape ({d}, {d})"),
            ));
        }
        for (k, m) in p.iter().enumerate() {
            check_finite("precisions_init", m.as_slice())?;
            check_symmetric(&format!("precisions_init[{k}]"), m)?;
        }
    }
    Ok(())
}
