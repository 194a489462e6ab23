//! `taskseq fit`: a full-covariance GMM of demonstration CSV columns, printed or saved as JSON.

use std::path::{Path, PathBuf};

use nalgebra::DMatrix;
use serde_json::{Value, json};
use taskseq_core::Error;
use taskseq_core::demos::file::{Columns, expand_patterns, parse_table};
use taskseq_core::mixture::gmm::{Gmm, GmmConfig, InitMethod};

use crate::failure::{Failure, runtime};
use crate::guard::{Output, refuse_overwriting};
use crate::terminal::print_json;

/// `fit`'s options.
pub struct FitArgs {
    /// Demonstration files or glob patterns.
    pub patterns: Vec<String>,
    /// Model the joint columns (else x, y, z) next to t.
    pub joint_space: bool,
    /// Number of components.
    pub components: usize,
    /// Initialization method name.
    pub init: String,
    /// Covariance regularization.
    pub reg_covar: f64,
    /// Seed of the random initializations.
    pub seed: u64,
    /// Where to write the model (default: stdout).
    pub out: Option<PathBuf>,
}

/// Fits the GMM and prints or writes it.
pub fn run(args: &FitArgs) -> Result<(), Failure> {
    let init = InitMethod::parse(&args.init)?;
    let files = expand_patterns(&args.patterns, Path::new("."), "--demos")?;
    let space = if args.joint_space {
        Columns::Joints
    } else {
        Columns::Position
    };
    let (columns, rows) = read_columns(&files, space)?;
    let x = DMatrix::from_fn(rows.len(), columns.len(), |i, j| rows[i][j]);
    let cfg = GmmConfig {
        n_components: args.components,
        init,
        reg_covar: args.reg_covar,
        seed: args.seed,
        ..Default::default()
    };
    let g = Gmm::fit(&x, &cfg)?;
    let model = model_json(&g, &x, &columns, &files)?;
    match &args.out {
        Some(path) => {
            refuse_overwriting("--out", Output::File(path), &files)?;
            let text = serde_json::to_string_pretty(&model)
                .map_err(|e| runtime(format!("encoding JSON: {e}")))?;
            taskseq_core::atomic::write_file(path, text.as_bytes())?;
            tracing::info!(
                "fitted {} components on {} samples from {} file(s); wrote {}",
                args.components,
                rows.len(),
                files.len(),
                path.display()
            );
            Ok(())
        }
        None => print_json(&model),
    }
}

/// The columns the model covers (t, then x, y, z or the joints: the core's
/// [`Table::select`](taskseq_core::demos::file::Table::select)) and every file's rows of them;
/// the files must agree on the columns.
fn read_columns(
    files: &[PathBuf],
    columns: Columns,
) -> Result<(Vec<String>, Vec<Vec<f64>>), Failure> {
    let mut names: Option<Vec<String>> = None;
    let mut rows: Vec<Vec<f64>> = Vec::new();
    for f in files {
        let text = std::fs::read_to_string(f).map_err(|source| Error::Io {
            path: f.clone(),
            source,
        })?;
        let table = parse_table(&text, f)?;
        let (wanted, selected) = table.select(f, columns)?;
        match &names {
            None => names = Some(wanted),
            Some(c) if *c != wanted => {
                return Err(Error::Parse {
                    path: f.clone(),
                    position: Some((table.header_line, 1)),
                    message: format!(
                        "columns {} differ from the first file's {}",
                        wanted.join(","),
                        c.join(",")
                    ),
                }
                .into());
            }
            _ => {}
        }
        rows.extend(selected);
    }
    Ok((names.unwrap_or_default(), rows))
}

/// The fitted model as JSON, with the data's scores.
fn model_json(
    g: &Gmm,
    x: &DMatrix<f64>,
    columns: &[String],
    files: &[PathBuf],
) -> Result<Value, Failure> {
    let mat = |m: &DMatrix<f64>| -> Value {
        Value::Array(
            (0..m.nrows())
                .map(|i| json!((0..m.ncols()).map(|j| m[(i, j)]).collect::<Vec<_>>()))
                .collect(),
        )
    };
    Ok(json!({
        "columns": columns,
        "files": files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>(),
        "n_samples": x.nrows(),
        "weights": g.weights().as_slice(),
        "means": mat(g.means()),
        "covariances": g.covariances().iter().map(mat).collect::<Vec<_>>(),
        "n_iter": g.n_iter(),
        "converged": g.converged(),
        "score": g.score(x)?,
        "bic": g.bic(x)?,
        "aic": g.aic(x)?,
    }))
}
